"""The run modes (scripted CCL, DSI, the living fleet): what to start and how to drive it."""
