"""``egonorm characters``: the shipped avatars and their key proportions."""

from __future__ import annotations

import argparse

from egonorm_server.characters import list_characters, load_character

from egonorm_core.character import proportions_of

NAME = "characters"
HELP = "list the avatars in configs/characters with their key proportions"

_COLUMNS = (("height", "height"), ("arm_span", "span"), ("leg_length", "legs"),
            ("upper_arm", "u.arm"), ("lower_arm", "l.arm"), ("shoulder_width", "shoulders"),
            ("hip_width", "hips"), ("thickness", "thick"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("names", nargs="*", help="only these characters (names, .toml or .bvh)")


def run(args: argparse.Namespace) -> int:
    """Print the table (metres)."""
    names = args.names or list_characters()
    head = f"{'name':<12}" + "".join(f"{label:>10}" for _, label in _COLUMNS)
    print(head + "   (metres; thickness is relative)")
    for name in names:
        ch = load_character(name)
        prop = proportions_of(ch)
        row = f"{ch.name:<12}" + "".join(f"{prop.get(k, float('nan')):>10.3f}"
                                         for k, _ in _COLUMNS)
        print(row + (f"   {ch.description}" if ch.description else ""))
    return 0
