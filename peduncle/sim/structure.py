"""Plant structure beyond the default plant, opt-in: the node's fork and the 3D calyx.

- ``fork``: the node the peduncle hangs from carries 1-2 more shoots about as thick as the
  peduncle (a pepper shoot forks at every fruit node; `SceneBuilder.add_fork`).
- ``calyx``: the calyx in 3D, a cup clasping the peduncle's base and 5-7 sepals over the fruit's
  shoulders (`SceneBuilder.add_calyx`, `meshes.sepal`), besides the calyx painted on the fruit.

Their parameters are `[plant]` keys with defaults in `params.PLANT_DEFAULTS`. With both off
(`Structure()`, the default) a scene is built exactly as without them: no random draw is made
for either, so every default scene is what it was before they existed (docs/simulator.md,
"Node fork and 3D calyx (opt-in)").
"""

from __future__ import annotations

from dataclasses import dataclass

PARTS = ("fork", "calyx")
SPELLINGS = "none, fork, calyx, fork,calyx or all"


@dataclass(frozen=True)
class Structure:
    fork: bool = False
    calyx: bool = False

    @property
    def plain(self) -> bool:
        """Neither: the default plant."""
        return not (self.fork or self.calyx)

    @property
    def parts(self) -> tuple[str, ...]:
        return tuple(p for p in PARTS if getattr(self, p))

    def describe(self) -> str:
        """`none`, `fork`, `calyx` or `fork,calyx` (what trip.json and the metadata hold)."""
        return ",".join(self.parts) or "none"


PLAIN = Structure()  # the default plant: neither


def parse_structure(text: str | Structure | None) -> Structure:
    """`none` (or None), `fork`, `calyx`, `all`, or a comma list of `PARTS` (any order, case
    ignored); anything else is a ValueError."""
    if isinstance(text, Structure):
        return text
    if text is None:
        return PLAIN
    if not isinstance(text, str):
        raise ValueError(f"plant structure must be a string ({SPELLINGS}), got {text!r}")
    words = [t.strip() for t in text.strip().lower().split(",")]
    if words == ["none"]:
        return PLAIN
    if words == ["all"]:
        return Structure(fork=True, calyx=True)
    unknown = [w for w in words if w not in PARTS]
    if unknown or not words:
        raise ValueError(
            f"unknown plant structure {text!r} (known: {SPELLINGS}; a comma list of "
            f"{', '.join(PARTS)})"
        )
    return Structure(**{p: p in words for p in PARTS})
