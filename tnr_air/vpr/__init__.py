"""Place recognition: global descriptors (stage 1), histogram of shifts (stage 2), the two-stage recogniser."""
