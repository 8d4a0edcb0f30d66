"""The dose: the coil's E-field on the cortex (its dipole model, the sphere model, depth, orientation, %MSO) and the skull along a focused-ultrasound beam."""
