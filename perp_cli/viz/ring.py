"""One frame of the ring: every car at its place, coloured by its speed, the advised car ringed
and its advice and its driver's command written beside it.

The frame ``RingEnv.render`` returns for ``render_mode="rgb_array"`` and every frame of
``perp replay``. Drawn headless with Pillow into a fixed-size array (``FRAME_SHAPE``): no
display and no matplotlib figure per frame, so a frame costs milliseconds and a replay of
hundreds is seconds. Speeds are coloured with the time–space diagrams' colormap (red for
stopped, green for free flow), so a wave looks the same in both. Positions run clockwise from
the top of the ring, the direction the cars drive. Nothing here simulates or reads the store.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

#: (height, width, channels) of every frame.
FRAME_SHAPE: tuple[int, int, int] = (480, 640, 3)
#: The time–space diagrams' colormap (``perp_cli.report.figures.SPEED_COLORMAP``; a test holds
#: the two equal): red for stopped, green for free flow.
SPEED_COLORMAP = "RdYlGn"

_CENTRE = (235.0, 250.0)
_RADIUS = 180.0
_CAR_RADIUS = 6
_EGO_RADIUS = 9
_PANEL_X = 452
_BACKGROUND = (255, 255, 255)
_ROAD = (215, 215, 215)
_INK = (20, 20, 20)
_MUTED = (110, 110, 110)


@dataclass(frozen=True)
class RingFrame:
    """What one frame shows. ``positions`` (m along the ring, in [0, circumference)) and
    ``speeds`` (m/s) have one entry per car, the advised one at ``ego_index``. Speeds are
    coloured from 0 (red) to ``speed_scale`` (green), and ``scale_label`` says under the
    colour bar what that top is (``RingEnv.render``'s and a replay's differ);
    ``advised_speed`` and ``driver_speed`` are written beside the advised car ("–" where
    None: before the first decision), unless ``advice_recorded`` is False (a replay: ``note``
    says why)."""

    positions: np.ndarray
    speeds: np.ndarray
    ego_index: int
    circumference: float
    speed_scale: float
    time_s: float | None = None
    advised_speed: float | None = None
    driver_speed: float | None = None
    title: str = ""
    note: str = ""
    advice_recorded: bool = True
    scale_label: str = ""
    #: Each car's lane (0 the rightmost, drawn outermost) on a ring of several lanes; None
    #: on one lane, whose frame is drawn as it always was.
    lanes: np.ndarray | None = None


@functools.cache
def _palette() -> np.ndarray:
    """256 RGB colours of ``SPEED_COLORMAP``, from 0 to ``speed_scale``."""
    from matplotlib import colormaps

    rgba = colormaps[SPEED_COLORMAP](np.linspace(0.0, 1.0, 256))
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


@functools.cache
def _font(size: int):
    """DejaVu Sans, which matplotlib ships (Pillow's own font has no δ or –)."""
    from matplotlib import font_manager
    from PIL import ImageFont

    try:
        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except OSError:
        return ImageFont.load_default()


def drawing() -> dict:
    """What a frame is drawn with, for a drawing elsewhere to be the same (``perp drive``'s
    page draws it live in a canvas): the frame's size, the ring, the cars, the colours and
    the colormap as 64 RGB steps from 0 to the speed scale."""
    height, width, _ = FRAME_SHAPE
    steps = np.linspace(0, 255, 64).round().astype(int)
    return {
        "width": width,
        "height": height,
        "centre": list(_CENTRE),
        "radius": _RADIUS,
        "car_radius": _CAR_RADIUS,
        "ego_radius": _EGO_RADIUS,
        "panel_x": _PANEL_X,
        "background": list(_BACKGROUND),
        "road": list(_ROAD),
        "ink": list(_INK),
        "muted": list(_MUTED),
        "palette": _palette()[steps].tolist(),
    }


def speed_colour(speed: float, scale: float) -> tuple[int, int, int]:
    """The colour of ``speed`` (m/s) on a scale from 0 (red) to ``scale`` (green)."""
    share = 0.0 if not scale > 0 or not math.isfinite(speed) else min(max(speed / scale, 0), 1)
    r, g, b = _palette()[round(share * 255)]
    return int(r), int(g), int(b)


def _place(position: float, circumference: float, radius: float) -> tuple[float, float]:
    angle = 2.0 * math.pi * (position % circumference) / circumference
    return _CENTRE[0] + radius * math.sin(angle), _CENTRE[1] - radius * math.cos(angle)


#: How far apart (px) the circles of a ring's lanes are drawn, lane 0 on the outer one.
_LANE_SPACING = 16.0


def _lane_radius(frame: RingFrame, index: int) -> float:
    return _RADIUS if frame.lanes is None else _RADIUS - _LANE_SPACING * float(frame.lanes[index])


def car_pixel(position: float, circumference: float) -> tuple[int, int]:
    """The (x, y) pixel at the centre of the car whose front bumper is at ``position``."""
    x, y = _place(position, circumference, _RADIUS)
    return round(x), round(y)


def ego_label(frame: RingFrame) -> str:
    """What is written beside the advised car: its speed, and its advice and its driver's
    command where the frame has them."""
    label = f"advised car: {_speed_text(float(frame.speeds[frame.ego_index]))}"
    if frame.advice_recorded:
        label += (
            f"\nadvice {_speed_text(frame.advised_speed)}\ndriver {_speed_text(frame.driver_speed)}"
        )
    return label


def _speed_text(speed: float | None) -> str:
    return "–" if speed is None or not math.isfinite(speed) else f"{speed:.1f} m/s"


def _wrap(text: str, width: int) -> list[str]:
    lines: list[str] = []
    for word in text.split():
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines


def draw_ring(frame: RingFrame) -> np.ndarray:
    """The frame as an array of ``FRAME_SHAPE``, dtype uint8."""
    array = np.asarray(draw_ring_image(frame), dtype=np.uint8)
    assert array.shape == FRAME_SHAPE
    return array


def draw_ring_image(frame: RingFrame):
    """The frame as an RGB ``PIL.Image`` of ``FRAME_SHAPE`` (what ``draw_ring`` returns as an
    array; a replay writes it as it is)."""
    from PIL import ImageDraw

    scale = float(frame.speed_scale)
    image = _background(frame.title, frame.note, scale, frame.scale_label).copy()
    draw = ImageDraw.Draw(image)
    positions = np.asarray(frame.positions, dtype=float)
    speeds = np.asarray(frame.speeds, dtype=float)
    for index, (position, speed) in enumerate(zip(positions, speeds, strict=True)):
        if index == frame.ego_index:
            continue  # drawn last, on top
        x, y = _place(position, frame.circumference, _lane_radius(frame, index))
        r = _CAR_RADIUS
        draw.ellipse((x - r, y - r, x + r, y + r), fill=speed_colour(speed, frame.speed_scale),
                     outline=_MUTED)  # fmt: skip
    ego_position = float(positions[frame.ego_index])
    ego_speed = float(speeds[frame.ego_index])
    x, y = _place(ego_position, frame.circumference, _lane_radius(frame, frame.ego_index))
    r = _EGO_RADIUS
    draw.ellipse((x - r, y - r, x + r, y + r), fill=speed_colour(ego_speed, frame.speed_scale),
                 outline=_INK, width=3)  # fmt: skip
    # The advice beside the advised car, inside the ring where there is room for it.
    lx, ly = _place(ego_position, frame.circumference, _RADIUS - 62)
    draw.line((x, y, *_place(ego_position, frame.circumference, _RADIUS - 22)), fill=_INK)
    draw.multiline_text(
        (lx, ly), ego_label(frame), fill=_INK, font=_font(13), anchor="mm", align="center"
    )
    lines = []
    if frame.time_s is not None:
        lines.append(f"t = {frame.time_s:.1f} s")
    lines.append(f"{len(speeds)} cars, mean {_speed_text(float(np.mean(speeds)))}")
    top = 16 + len(_title_lines(frame.title)) * 20
    draw.multiline_text((_PANEL_X, top), "\n".join(lines), fill=_INK, font=_font(14), spacing=5)
    return image


def _title_lines(title: str) -> list[str]:
    return _wrap(title, 24) if title else []


@functools.lru_cache(maxsize=8)
def _background(title: str, note: str, scale: float, scale_label: str = ""):
    """What every frame of one replay shares — the road, the title, the colour scale, the
    note — drawn once (text is most of a frame's cost) and copied per frame."""
    from PIL import Image, ImageDraw

    height, width, _ = FRAME_SHAPE
    image = Image.new("RGB", (width, height), _BACKGROUND)
    draw = ImageDraw.Draw(image)
    cx, cy = _CENTRE
    road = 2 * _CAR_RADIUS + 4
    draw.ellipse(
        (cx - _RADIUS - road / 2, cy - _RADIUS - road / 2, cx + _RADIUS + road / 2,
         cy + _RADIUS + road / 2),
        outline=_ROAD, width=road,
    )  # fmt: skip
    small = _font(12)
    if title:
        draw.multiline_text(
            (_PANEL_X, 16), "\n".join(_title_lines(title)), fill=_INK, font=_font(14), spacing=5
        )
    _colour_bar(draw, scale, scale_label, small)
    if note:
        text = "\n".join(_wrap(note, 28))
        draw.multiline_text((_PANEL_X, height - 70), text, fill=_MUTED, font=small, spacing=3)
    return image


def _colour_bar(draw, scale: float, label: str, font) -> None:
    top, bottom, left = 200, 360, _PANEL_X
    palette = _palette()
    for row in range(top, bottom + 1):
        share = (bottom - row) / (bottom - top)
        colour = tuple(int(c) for c in palette[round(share * 255)])
        draw.line((left, row, left + 16, row), fill=colour)
    draw.rectangle((left, top, left + 16, bottom), outline=_MUTED)
    draw.text((left + 22, top), f"{scale:.0f} m/s", fill=_INK, font=font, anchor="lm")
    if label:  # what the top is: one scale is the lane's limit, another a rollout's fastest
        draw.text((left + 22, top + 15), label, fill=_MUTED, font=font, anchor="lm")
    draw.text((left + 22, bottom), "0 m/s (stopped)", fill=_INK, font=font, anchor="lm")
    draw.text((left, top - 18), "speed", fill=_INK, font=font)
