"""The reporting edge: tables and figures, drawn from logs and summaries only."""
