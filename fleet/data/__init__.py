"""Files shipped with the fleet package (the embedded default scenario)."""
