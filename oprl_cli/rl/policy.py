"""Rebuild an exported policy network from the `policy` file's JSON description."""

from __future__ import annotations

from torch import nn

from oprl_cli.rl.bcq import BCQPolicy
from oprl_cli.rl.bear import BEARPolicy
from oprl_cli.rl.nets import Actor


def policy_from_config(d: dict) -> nn.Module:
    """Rebuild an exported policy network from its JSON description (the `policy` file)."""
    if d.get("kind") == "bcq":
        return BCQPolicy.from_config(d)
    if d.get("kind") == "bear":
        return BEARPolicy.from_config(d)
    return Actor.from_config(d)
