"""Tele-operation of the najafi2009 RCM wrist from a hand-controller (Najafi 2009, Ch. 3-4)."""
