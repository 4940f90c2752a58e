"""The DSI table from fleet runs."""
