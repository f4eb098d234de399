"""The sensor names agents declare: what a log records its driver saw. A light module of its own,
so that agents of every room can name them without importing each other."""

PRIVILEGED_SENSORS = ("priboot.privileged.sumo_state",)  # drivers that read SUMO's state itself
EXPERT_SENSORS = ("priboot.bev", "priboot.measurements")
