"""What a run shows a person: the terminal table and progress, the live Rerun view, records."""
