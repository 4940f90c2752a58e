"""CCL runs (paper Sec. V-A): a student meets teachers in turn; plan, drive, faults, mode."""
