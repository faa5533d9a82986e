"""Pure planning engine: world rules, space-time A*, reservations, negotiation, Karma,
assignment, metrics and safety. No I/O, no network, no global random state."""
