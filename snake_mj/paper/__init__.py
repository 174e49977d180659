"""The paper reproduction: every figure of Yona & Or and the table of its printed numbers."""
