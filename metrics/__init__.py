"""Route scoring: infraction detectors and DS / IRS rule sets (see the route-scoring issue)."""
