"""How robots and hubs start: the hub, its clients, certificates, robot processes, zygote."""
