"""A participant's head: the MRI read and checked, the skin, the MNI warp, the brain, the landmarks, and the subject folder that holds them."""
