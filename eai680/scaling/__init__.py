"""Analog scaling: from a problem's unscaled equations to a scaled, runnable patch.

``problem`` parses a problem file (docs/PROBLEM_FORMAT.md), ``algebra`` splits each
equation into coefficient groupings and signal factors, ``mechanize`` turns them into
amplifiers, pots and signs, ``emit`` writes the patch and ``derive`` the derivation a
teacher writes; ``rescale`` proposes new maxima from a run of a patch.
"""
