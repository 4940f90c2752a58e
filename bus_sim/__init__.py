"""The bus substrate (Bus interface, Zenoh implementation, link model, clock) and the simulated world."""
