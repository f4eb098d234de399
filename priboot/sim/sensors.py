"""The sensor names agents declare: what a log records its driver saw. A light module of its own,
so that agents of every room can name them without importing each other."""

PRIVILEGED_SENSORS = ("priboot.privileged.sumo_state",)  # drivers that read SUMO's state itself
# The expert's BEV, its measurements, and the route's centre line (11 points 0-15 m ahead, carried
# in the measurements since layout v2): privileged route geometry, so results name it.
EXPERT_SENSORS = ("priboot.bev", "priboot.measurements", "priboot.route_centre_line")
