"""Independent checks of a gain: post-check, envelope cost, second-order test, time responses."""
