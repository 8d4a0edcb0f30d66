"""The devices in the room: robot kinematics (Pinocchio), simulated hardware and tracker, controllers, the safety supervisor. Knows nothing about plans or the app."""
