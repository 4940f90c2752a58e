"""Robot roles (teacher, student, DSI node, aggregator); each runs as its own OS process."""
