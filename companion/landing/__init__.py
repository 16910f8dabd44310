"""The landing state machine: one phase per state, each with entry check, step, timeout, exits."""
