"""The living fleet: robots that drive the campus in virtual time and learn from each other."""
