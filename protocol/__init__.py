"""The wire contract: one msgspec Struct per message, one codec, every key expression."""
