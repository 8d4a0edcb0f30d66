"""A stimulation session's devices and rules: the stimulator and its pulse gate, the muscle's
response (simulated MEP model, or EMG over Lab Streaming Layer), motor-threshold hunting,
hotspot search and motor-map statistics.

Layer: a sibling of `robots.sim` (it may import robots.models/control/io, never planning or
the app). The E-field lives in `planning.dose.sphere`; the app layer (app/tms_motor.py) computes
the effective field at the hotspot for each pulse and hands the number to `mep.MepModel`,
so the model here stays a function of V/m and knows no head geometry.
"""
