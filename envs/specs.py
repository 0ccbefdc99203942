"""Part and board specifications: the data a user writes to add a part or a board, no code.

All lengths in the specs are millimetres and all colours RGB(A) in [0, 1]; the scene builder converts
to SI units. A spec is validated on construction, and unknown keys are rejected with their names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

PIN_SHAPES = ("capsule", "box", "cylinder")
BODY_SHAPES = ("box", "cylinder")
PART_KINDS = ("electronic", "block")


def _from_mapping(cls, data: Mapping[str, Any], where: str):
    if not isinstance(data, Mapping):
        raise TypeError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    return cls(**data)


def _check_color(color: Sequence[float], where: str) -> tuple[float, ...]:
    color = tuple(float(c) for c in color)
    if len(color) not in (3, 4) or not all(0.0 <= c <= 1.0 for c in color):
        raise ValueError(f"{where}: colour must be 3 or 4 values in [0, 1], got {color}")
    return color if len(color) == 4 else (*color, 1.0)


def _check_positive(values: Sequence[float], where: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if not all(v > 0 for v in values):
        raise ValueError(f"{where}: sizes must be > 0, got {values}")
    return values


@dataclasses.dataclass(frozen=True)
class PinSpec:
    """One lead or peg that must enter its own hole.

    `size` is (diameter,) for capsule/cylinder pins and (x, y) for box pins; `length` is how far the
    pin reaches below the part body. Capsule tips are rounded (they self-align within the hole chamfer).
    """

    pos: tuple[float, float]
    shape: str = "capsule"
    size: tuple[float, ...] = (0.8,)
    length: float = 3.0

    def __post_init__(self):
        if self.shape not in PIN_SHAPES:
            raise ValueError(f"pin shape {self.shape!r} is unknown; allowed: {list(PIN_SHAPES)}")
        object.__setattr__(self, "pos", tuple(float(v) for v in self.pos))
        if len(self.pos) != 2:
            raise ValueError(f"pin pos must be (x, y) in mm, got {self.pos}")
        size = _check_positive(self.size, f"pin at {self.pos}")
        expected = 2 if self.shape == "box" else 1
        if len(size) != expected:
            raise ValueError(f"{self.shape} pin size must have {expected} value(s), got {size}")
        object.__setattr__(self, "size", size)
        _check_positive((self.length,), f"pin at {self.pos} length")

    @property
    def footprint(self) -> tuple[float, float]:
        """Full (x, y) extent of the pin cross-section, mm."""
        return (self.size[0], self.size[1]) if self.shape == "box" else (self.size[0], self.size[0])


@dataclasses.dataclass(frozen=True)
class BodySpec:
    """The part body above the pins. `size` is (x, y, z) for a box, (diameter, height) for a cylinder."""

    shape: str = "box"
    size: tuple[float, ...] = (10.0, 10.0, 8.0)
    color: tuple[float, ...] = (0.1, 0.1, 0.1)

    def __post_init__(self):
        if self.shape not in BODY_SHAPES:
            raise ValueError(f"body shape {self.shape!r} is unknown; allowed: {list(BODY_SHAPES)}")
        size = _check_positive(self.size, "body")
        expected = 3 if self.shape == "box" else 2
        if len(size) != expected:
            raise ValueError(f"{self.shape} body size must have {expected} values, got {size}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "color", _check_color(self.color, "body"))

    @property
    def height(self) -> float:
        return self.size[-1]

    @property
    def half_extent_xy(self) -> tuple[float, float]:
        return (self.size[0] / 2, self.size[1] / 2) if self.shape == "box" else (self.size[0] / 2,) * 2


@dataclasses.dataclass(frozen=True)
class PartSpec:
    """A part held by the gripper: a body and the pins that go into the board.

    `seat_depth` is how deep (mm) the pin tips must be below the board surface for the part to count
    as seated; `default_board` names the board the part is evaluated on unless another is given.
    """

    name: str
    pins: tuple[PinSpec, ...]
    body: BodySpec = BodySpec()
    kind: str = "electronic"
    seat_depth: float = 1.0
    default_board: str = "pcb1"
    lead_color: tuple[float, ...] = (0.75, 0.75, 0.78)
    description: str = ""

    def __post_init__(self):
        if self.kind not in PART_KINDS:
            raise ValueError(f"part {self.name!r}: kind {self.kind!r} is unknown; allowed: {list(PART_KINDS)}")
        pins = tuple(
            p if isinstance(p, PinSpec) else _from_mapping(PinSpec, p, f"part {self.name!r} pin {i}")
            for i, p in enumerate(self.pins)
        )
        if not pins:
            raise ValueError(f"part {self.name!r} needs at least one pin")
        object.__setattr__(self, "pins", pins)
        if not isinstance(self.body, BodySpec):
            object.__setattr__(self, "body", _from_mapping(BodySpec, self.body, f"part {self.name!r} body"))
        object.__setattr__(self, "lead_color", _check_color(self.lead_color, f"part {self.name!r} lead_color"))
        for pin in pins:
            if pin.length <= self.seat_depth:
                raise ValueError(
                    f"part {self.name!r}: pin length {pin.length} mm must exceed seat_depth {self.seat_depth} mm"
                )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], name: str | None = None) -> PartSpec:
        data = dict(data)
        if name is not None:
            data.setdefault("name", name)
        return _from_mapping(cls, data, f"part {data.get('name', '?')!r}")

    @property
    def pin_length(self) -> float:
        return max(p.length for p in self.pins)

    @property
    def radius(self) -> float:
        """Radius (mm) of the circle around the footprint centre that contains body and pins."""
        hx, hy = self.body.half_extent_xy
        r_body = (hx**2 + hy**2) ** 0.5
        r_pins = max((p.pos[0] ** 2 + p.pos[1] ** 2) ** 0.5 + max(p.footprint) / 2 for p in self.pins)
        return max(r_body, r_pins)


@dataclasses.dataclass(frozen=True)
class DistractorSpec:
    """A component already placed on the board (PCBA): a visual and physical distractor."""

    pos: tuple[float, float]
    shape: str = "box"
    size: tuple[float, ...] = (6.0, 4.0, 5.0)
    color: tuple[float, ...] = (0.2, 0.2, 0.2)

    def __post_init__(self):
        object.__setattr__(self, "pos", tuple(float(v) for v in self.pos))
        BodySpec(shape=self.shape, size=self.size, color=self.color)  # same validation as a part body
        object.__setattr__(self, "size", tuple(float(v) for v in self.size))
        object.__setattr__(self, "color", _check_color(self.color, "distractor"))


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """A board with true through-holes at the footprint of every part it can receive.

    `footprints` maps a part name to the (x, y) position (mm, board frame, board centre = origin) of
    that part's footprint; holes are cut for every footprint, each hole `clearance` mm wider than its
    pin. `pad_width` is the copper ring drawn around each hole.
    """

    name: str
    footprints: Mapping[str, tuple[float, float]]
    size: tuple[float, float] = (110.0, 110.0)
    thickness: float = 1.6
    clearance: float = 0.3
    laminate_color: tuple[float, ...] = (0.05, 0.35, 0.12)
    pad_color: tuple[float, ...] = (0.85, 0.55, 0.25)
    pad_width: float = 0.5
    distractors: tuple[DistractorSpec, ...] = ()
    description: str = ""

    def __post_init__(self):
        fps = {str(k): tuple(float(v) for v in xy) for k, xy in dict(self.footprints).items()}
        if not fps:
            raise ValueError(f"board {self.name!r} needs at least one footprint")
        object.__setattr__(self, "footprints", fps)
        object.__setattr__(self, "size", _check_positive(self.size, f"board {self.name!r} size"))
        _check_positive((self.thickness,), f"board {self.name!r} thickness")
        if self.clearance <= 0:
            raise ValueError(f"board {self.name!r}: clearance must be > 0 mm (true holes), got {self.clearance}")
        object.__setattr__(self, "laminate_color", _check_color(self.laminate_color, "laminate_color"))
        object.__setattr__(self, "pad_color", _check_color(self.pad_color, "pad_color"))
        ds = tuple(
            d if isinstance(d, DistractorSpec) else _from_mapping(DistractorSpec, d, f"board {self.name!r} distractor {i}")
            for i, d in enumerate(self.distractors)
        )
        object.__setattr__(self, "distractors", ds)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], name: str | None = None) -> BoardSpec:
        data = dict(data)
        if name is not None:
            data.setdefault("name", name)
        return _from_mapping(cls, data, f"board {data.get('name', '?')!r}")

    def footprint_of(self, part: PartSpec) -> tuple[float, float]:
        if part.name not in self.footprints:
            raise ValueError(
                f"board {self.name!r} has no footprint for part {part.name!r}; "
                f"it has footprints for {sorted(self.footprints)}"
            )
        return self.footprints[part.name]
