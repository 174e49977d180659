"""The MuJoCo engine of the three-link snake and everything that needs both engines."""
