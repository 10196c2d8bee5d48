"""The geometric detector's surface vocabulary: the words a prompt may use, and their kinds.

Each kind is a geometric model over the cloud in the arm's base frame (z up), read by
:mod:`perception.geometric`. A phrase names a kind when one of the kind's synonyms appears in
it as whole words, case and plural insensitive ('white table', 'Bed Rails', 'the geriatric
chair'); the longest synonym found wins ('bedside table' is a table, 'bed rail' a rail). A
phrase with none is an error: the geometric backend cannot know what it names, and says to
use ``grounding-dino`` (an open-vocabulary detector, weights of the user's own) instead.

The sizes and heights the models use come from real furniture (``docs/perception.md`` gives
each source): over-bed and bedside tables 0.7 to 1.1 m high (height-adjustable products),
chair seats 0.35 to 0.65 m (office and geriatric chairs), armrests about 0.2 m above the seat
and 50 to 150 mm wide, grab bars 1 1/4 to 2 in (32 to 51 mm, ADA 609.2.1), bed side rails
at least 220 mm above the mattress (IEC 60601-2-52) on bars of 25 to 40 mm.
"""

from __future__ import annotations

import re
from typing import Literal

from uvd.errors import ConfigError

Kind = Literal[
    "table", "rail", "seat", "chair", "armrest", "backrest", "floor", "bed", "wall", "handle"
]

#: kind -> the phrases that name it (one table; README lists it too)
VOCABULARY: dict[Kind, tuple[str, ...]] = {
    "table": (
        "table",
        "tabletop",
        "table top",
        "desk",
        "tray",
        "over-bed table",
        "overbed table",
        "bedside table",
        "nightstand",
        "night stand",
        "counter",
        "countertop",
        "shelf",
    ),
    "rail": (
        "rail",
        "railing",
        "bed rail",
        "side rail",
        "siderail",
        "handrail",
        "hand rail",
        "grab bar",
        "bar",
    ),
    "seat": ("seat", "chair seat", "stool"),
    "chair": ("chair", "armchair", "wheelchair"),
    "armrest": ("armrest", "arm rest"),
    "backrest": ("backrest", "back rest", "chair back"),
    "floor": ("floor", "ground"),
    "bed": ("bed", "mattress"),
    "wall": ("wall", "door", "cabinet door", "cabinet", "locker"),
    "handle": ("handle", "door handle", "knob", "door knob", "doorknob", "pull"),
}

#: what each kind is, in one line each (docs and the error message)
DESCRIPTION: dict[Kind, str] = {
    "table": "the highest large horizontal plane (table height when the floor is in view)",
    "rail": "long thin horizontal bars above the bed (15 to 60 mm, at least 0.3 m long)",
    "seat": "the seat plane (the highest seat-sized horizontal plane)",
    "chair": "the seat plane, the armrests beside and above it and the backrest behind it",
    "armrest": "narrow horizontal strips beside and above the seat",
    "backrest": "the near-vertical surface behind the seat",
    "floor": "the lowest large horizontal plane",
    "bed": "the largest horizontal plane (the mattress)",
    "wall": "the largest vertical plane",
    "handle": "small protrusions from the largest vertical plane",
}


def _words(text: str) -> list[str]:
    out = []
    for w in re.findall(r"[a-z0-9]+", text.lower().replace("-", " ")):
        if len(w) > 4 and w.endswith("ies"):
            w = w[:-3] + "y"
        elif len(w) > 3 and w.endswith(("ches", "shes", "xes")):
            w = w[:-2]
        elif len(w) > 3 and w.endswith("s") and not w.endswith("ss"):
            w = w[:-1]
        out.append(w)
    return out


_TABLE: list[tuple[tuple[str, ...], Kind]] = sorted(
    ((tuple(_words(s)), k) for k, syns in VOCABULARY.items() for s in syns),
    key=lambda e: -len(e[0]),
)


def kind_of(phrase: str) -> Kind | None:
    """The kind a phrase names, or None (see the module docstring)."""
    w = _words(phrase)
    for syn, kind in _TABLE:  # longest synonym first
        n = len(syn)
        if any(tuple(w[i : i + n]) == syn for i in range(len(w) - n + 1)):
            return kind
    return None


def unknown_phrase_message(phrase: str) -> str:
    kinds = ", ".join(f"{k} ({VOCABULARY[k][0]}...)" for k in VOCABULARY)
    return (
        f"prompt {phrase!r}: the geometric detector knows the surfaces {kinds}; name one of "
        "them, or set perception.detector.backend: grounding-dino (with its weights) for "
        "other words"
    )


def require_kind(phrase: str) -> Kind:
    """The kind of a target phrase; ConfigError (exit 2, one line) when it names none."""
    k = kind_of(phrase)
    if k is None:
        raise ConfigError(unknown_phrase_message(phrase))
    return k
