"""Safety: one checker answers "is the pad clear, and how sure"; the phases only ask it."""
