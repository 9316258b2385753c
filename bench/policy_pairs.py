"""The command line of the bench scripts that study policies on scenarios: ``POLICY:SCENARIO``
pairs, ``--episodes`` and ``--seed``."""

from __future__ import annotations

import argparse


def parse_pairs(doc: str) -> tuple[list[tuple[str, str]], argparse.Namespace]:
    """``[(policy, scenario)]`` from the command line, and the parsed arguments (with
    ``episodes`` and ``seed``); ``doc`` is the script's help text."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("pairs", nargs="+", help="POLICY:SCENARIO")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    pairs = []
    for pair in args.pairs:
        policy, sep, scenario = pair.rpartition(":")
        if not sep or not policy or not scenario:
            p.error(f"pairs: {pair!r} is not POLICY:SCENARIO")
        pairs.append((policy, scenario))
    return pairs, args
