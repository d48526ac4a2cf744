"""The name ``s2s train`` gives a policy it was not told to name: one rule, read by the report's rows and the
reproduce plan too, so a renamed rule fails at import instead of leaving a table row empty."""

from __future__ import annotations

PREFIX = "policy-"


def policy_name(family: str, schedule: str = "asphalt", obs: str = "full", oracle: bool = False,
                last_action: bool = True) -> str:
    """``policy-<family>-<schedule>-<obs>[-oracle][-no-last-action]``."""
    return f"{PREFIX}{family}-{schedule}-{obs}" + ("-oracle" if oracle else "") \
        + ("" if last_action else "-no-last-action")
