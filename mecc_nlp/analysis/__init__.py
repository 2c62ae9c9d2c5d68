"""Independent checks of a gain: verification, post-check, envelope cost, second-order test, time responses."""
