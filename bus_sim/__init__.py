"""The bus (Bus interface, Zenoh implementation, loopback configs) and the simulated world."""
