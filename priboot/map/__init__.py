"""The map: a town's lanes, junctions, signals and stop lines (`Town`), nearest-lane queries, the
drivable area, route paths along it, stop-line geometry, and plane geometry. No simulator runtime
and no town build pipeline at import time: `Town.load` builds a town by name only when asked."""
