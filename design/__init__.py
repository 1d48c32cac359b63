"""`worm-design`: from measured runs to a drive that works on the machine they came from."""
