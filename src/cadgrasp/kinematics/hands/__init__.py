"""Built-in hand specs (LEAP, Allegro), registered lazily on first lookup."""

_done = False


def register_builtin() -> None:
    global _done
    if _done:
        return
    _done = True
    from cadgrasp.kinematics.hands import allegro, leap
    from cadgrasp.kinematics.spec import register_hand

    register_hand("leap", leap.make_spec, overwrite=True)
    register_hand("allegro", allegro.make_spec, overwrite=True)
