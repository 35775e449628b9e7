"""``ftc-ros check``: the papers' assumptions for any scenario (dispatch on the system)."""
from __future__ import annotations


def check_any(scn):
    """Assumption report (``.ok``, ``.text()``) for a Kamali or cooperating-arms scenario."""
    if getattr(scn, 'system', 'kamali') == 'cooperating_arms':
        from .core.arms_engine import check_arms_scenario
        return check_arms_scenario(scn)
    from .core.assumptions import check_scenario
    return check_scenario(scn)
