"""Where the tool goes: coil and transducer poses on the scalp, paths over it, whether a robot reaches them, where its base mounts, and aiming a held tool."""
