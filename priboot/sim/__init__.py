"""The live simulation: the SUMO world and its ego (vehicle model, background traffic, driver
profiles), the agents that drive in it, route sets, and the runner and recorder that drive
routes and write logs; FCD import of other SUMO scenarios."""
