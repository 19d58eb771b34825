"""Capture planning: the lights (captures) that make a fit's parameters most certain, from the
Fisher information of the fit layer. The public names are re-exported by `phongfit`."""
