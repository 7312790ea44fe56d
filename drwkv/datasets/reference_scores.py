"""D4RL's reference returns for normalised scores (random policy = 0, expert = 100).

These are D4RL's numbers for the v2 locomotion environments; we apply them to gymnasium's v5
environments too, which makes normalised scores on our own data approximate (see docs/datasets.md).
"""
from __future__ import annotations

# env family -> (random-policy return, expert return), from D4RL's infos.
D4RL_REFERENCE_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}


def locomotion_family(name: str) -> str | None:
    """'Hopper-v5', 'hopper-medium-v2' or '/data/hopper_medium.hdf5' -> 'hopper'; None if unknown."""
    lowered = name.lower()
    # halfcheetah before cheetah-free names; walker2d also matches "walker".
    for family, aliases in (("halfcheetah", ("halfcheetah", "half_cheetah", "cheetah")),
                            ("hopper", ("hopper",)),
                            ("walker2d", ("walker2d", "walker"))):
        if any(alias in lowered for alias in aliases):
            return family
    return None


def reference_scores(name: str) -> tuple[float | None, float | None]:
    family = locomotion_family(name)
    if family is None:
        return None, None
    return D4RL_REFERENCE_SCORES[family]
