"""The tick/task service: a sans-I/O brain and the runtime that moves its messages."""
