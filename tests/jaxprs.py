"""Walking a jaxpr in tests that check what a program is made of (which primitives, with which shapes)."""

from __future__ import annotations


def all_eqns(jaxpr):
    """Every equation of `jaxpr` and of the jaxprs inside its equations (scan bodies, cond branches, pjit)."""
    for eqn in jaxpr.eqns:
        yield eqn
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from all_eqns(inner)
