"""DSI runs (Appendix A): nodes and an aggregator sum exact statistics; plan, drive, check."""
