"""Built-in hand specs (LEAP, Allegro); registered by :mod:`cadgrasp.kinematics.registry`."""
