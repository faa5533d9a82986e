"""One robot: a sans-I/O brain and the runtime that moves its messages."""
