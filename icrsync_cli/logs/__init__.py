"""The log edge: MCAP writing and reading, Foxglove messages."""
