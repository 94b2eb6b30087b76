"""Gain-condition report printed before a run (filled in per law)."""
from __future__ import annotations


def gain_report(exp) -> list[str]:
    law = exp.make_law()
    fn = getattr(law, "gain_conditions", None)
    if fn is None:
        return [f"[gains] {law.registry_name}: no numerically checkable proof conditions"]
    return fn(exp.rig_params())
