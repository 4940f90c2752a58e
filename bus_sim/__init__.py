"""The simulation: bus, links and world.

The `Bus` every robot talks to (bus.py) with its Zenoh implementation (zenoh_bus.py, configs
in zenoh_config.py) and an in-process one (inbox_bus.py, a whole fleet in one process); the
link model in virtual time (link.py); and the simulated world the robots observe (world/).
"""
