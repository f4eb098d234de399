"""The default town and route sampling's defaults, in one place: `sample_routes`, a job's [routes], the env and every
command that samples routes read them here (no imports, so `priboot --help` stays fast)."""

DEFAULT_TOWN = "grid"
DEFAULT_MIN_ROUTE_LENGTH_M = 400.0
DEFAULT_DENSITY = "regular"
DEFAULT_SAMPLING_SEED = 0
