"""MCAP ledger writing/reading, replay and Rerun export."""
