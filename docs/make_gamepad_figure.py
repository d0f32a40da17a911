"""Draw the default gamepad maps (docs/gamepad.png) from ``teachers.gamepad.default_padmap``.

    python docs/make_gamepad_figure.py
"""

from __future__ import annotations

from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from teachers.gamepad import DEFAULT_DEAD_ZONE, SESSION_ROLES, control_label, default_padmap

ENVS = (("pendulum", 1, "Pendulum"), ("cartpole", 1, "Cart-Pole"), ("lunarlander", 2, "Lunar Lander"),
        ("other", 6, "any other task"))
PANEL_W, PANEL_H = 470, 500
BOUND, SESSION, IDLE, EDGE = (70, 130, 180), (150, 140, 60), (62, 62, 62), (200, 200, 200)
GLYPH = {"up": "↑", "down": "↓", "left": "←", "right": "→"}


def font(size: int) -> ImageFont.ImageFont:
    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default()


def fill(control: str, bound: set[str], session: set[str]) -> tuple[int, int, int]:
    return BOUND if control in bound else SESSION if control in session else IDLE


def draw_pad(draw: ImageDraw.ImageDraw, x0: int, y0: int, bound: set[str], session: set[str]) -> None:
    """A pad in the Xbox layout SDL names its controls by; bound controls blue, the session's buttons gold."""
    small, tiny = font(15), font(12)
    # triggers and shoulders
    for side, x in (("left", x0 + 100), ("right", x0 + 290)):
        draw.rounded_rectangle((x, y0, x + 80, y0 + 16), radius=6, fill=fill(f"{side}_trigger", bound, session),
                               outline=EDGE)
        draw.text((x + 40, y0 + 8), "LT" if side == "left" else "RT", fill=(255, 255, 255), font=tiny, anchor="mm")
        draw.rounded_rectangle((x - 4, y0 + 20, x + 84, y0 + 36), radius=6,
                               fill=fill(f"{side}_shoulder", bound, session), outline=EDGE)
        draw.text((x + 40, y0 + 28), "LB" if side == "left" else "RB", fill=(255, 255, 255), font=tiny, anchor="mm")
    draw.rounded_rectangle((x0 + 70, y0 + 40, x0 + 400, y0 + 200), radius=70, fill=(44, 44, 44), outline=EDGE)
    # d-pad
    cx, cy, s = x0 + 140, y0 + 105, 24
    for direction, (dx, dy) in {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}.items():
        x, y = cx + dx * s - s / 2, cy + dy * s - s / 2
        draw.rectangle((x, y, x + s, y + s), fill=fill(f"dpad_{direction}", bound, session), outline=EDGE)
        draw.text((x + s / 2, y + s / 2), GLYPH[direction], fill=(255, 255, 255), font=small, anchor="mm")
    draw.rectangle((cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2), fill=IDLE)
    # sticks, with the directions that correct
    for stick, (sx, sy) in (("left_stick", (x0 + 195, y0 + 160)), ("right_stick", (x0 + 275, y0 + 160))):
        draw.ellipse((sx - 20, sy - 20, sx + 20, sy + 20), fill=IDLE, outline=EDGE)
        for direction, (dx, dy) in {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}.items():
            on = f"{stick}_{direction}" in bound
            tip = (sx + dx * 34, sy + dy * 34)
            base = [(sx + dx * 24 + dy * 7, sy + dy * 24 + dx * 7), (sx + dx * 24 - dy * 7, sy + dy * 24 - dx * 7)]
            draw.polygon([tip, *base], fill=BOUND if on else (90, 90, 90))
        draw.text((sx, sy), "L" if stick.startswith("left") else "R", fill=(255, 255, 255), font=small, anchor="mm")
    # face buttons, positions as SDL names them (A at the bottom)
    fx, fy = x0 + 330, y0 + 105
    for name, (dx, dy) in {"y": (0, -1), "a": (0, 1), "x": (-1, 0), "b": (1, 0)}.items():
        x, y = fx + dx * 24, fy + dy * 24
        draw.ellipse((x - 12, y - 12, x + 12, y + 12), fill=fill(name, bound, session), outline=EDGE)
        draw.text((x, y), name.upper(), fill=(255, 255, 255), font=small, anchor="mm")
    # Back, Guide, Start
    for name, (x, y, w) in {"back": (x0 + 212, y0 + 88, 30), "start": (x0 + 258, y0 + 88, 30),
                            "guide": (x0 + 235, y0 + 60, 0)}.items():
        if w:
            draw.rounded_rectangle((x - w / 2, y - 8, x + w / 2, y + 8), radius=7, fill=fill(name, bound, session),
                                   outline=EDGE)
        else:
            draw.ellipse((x - 12, y - 12, x + 12, y + 12), fill=fill(name, bound, session), outline=EDGE)
        draw.text((x, y + 22 if w else y), control_label(name) if w else "G", fill=(230, 230, 230), font=tiny,
                  anchor="mm")


SHORT = {"left_shoulder": "LB", "right_shoulder": "RB", "left_trigger": "LT", "right_trigger": "RT"}


def where(controls: list[str]) -> tuple[str, str]:
    """(the device, the direction) of controls that differ only in device: "d-pad / left stick", "→"."""
    directions = {c.rsplit("_", 1)[-1] for c in controls}
    if len(directions) == 1 and directions <= set(GLYPH):
        devices = " / ".join("d-pad" if c.startswith("dpad") else c.rsplit("_", 1)[0].replace("_", " ")
                             for c in controls)
        return devices, GLYPH[directions.pop()]
    return "", " / ".join(SHORT.get(c, control_label(c)) for c in controls)


def legend(padmap, generic: bool) -> list[tuple[str, str]]:
    """(what it does, what to press) per line."""
    groups: dict[tuple[int, int], list[str]] = {}
    for control, binding in padmap.bindings.items():
        groups.setdefault(binding, []).append(control)
    lines = []
    if generic:
        for dim in range(padmap.action_dim):
            (device, more), (_, less) = where(groups[(dim, 1)]), where(groups[(dim, -1)])
            lines.append((f"action {dim}", f"{device + ':  ' if device else ''}{more} more, {less} less"))
        return lines
    for (dim, sign), controls in groups.items():
        device, direction = where(controls)
        lines.append((f"{direction}  {padmap.meanings[controls[0]]}",
                      f"{device.replace(' / ', ' or ')} {direction} · action {dim}, "
                      f"{'+1 (more)' if sign > 0 else '−1 (less)'}"))
    return lines


def main() -> None:
    image = Image.new("RGB", (PANEL_W * len(ENVS), PANEL_H + 60), (30, 30, 30))
    draw = ImageDraw.Draw(image)
    title, small = font(22), font(15)
    for i, (name, dims, pretty) in enumerate(ENVS):
        padmap = default_padmap(name, dims)
        x0 = i * PANEL_W + 20
        draw.text((x0, 14), pretty, fill=(240, 240, 240), font=title)
        draw_pad(draw, x0 - 20, 60, set(padmap.bindings), set(padmap.session.values()))
        y = 290
        for first, second in legend(padmap, generic=name == "other"):
            if name == "other":
                draw.text((x0, y), first, fill=(230, 230, 230), font=small)
                draw.text((x0 + 70, y), second, fill=(170, 170, 170), font=small)
                y += 26
            else:
                draw.text((x0, y), first, fill=(230, 230, 230), font=small)
                draw.text((x0 + 20, y + 18), second, fill=(150, 150, 150), font=small)
                y += 44
    session = default_padmap("pendulum", 1).session
    controls = "   ·   ".join(f"{control_label(session[role])}: {what}" for role, what in SESSION_ROLES.items())
    draw.text((20, PANEL_H + 6), f"every task:   {controls}   ·   hold to keep correcting   ·   a stick counts "
              f"past {DEFAULT_DEAD_ZONE:.0%} of its range, each axis on its own (a diagonal corrects two actions)",
              fill=(200, 200, 120), font=small)
    draw.text((20, PANEL_H + 30), "blue: corrects   ·   gold: steers the session   ·   names as SDL gives them "
              "(Xbox layout: A is the bottom face button on every pad)", fill=(150, 150, 150), font=small)
    out = Path(__file__).with_name("gamepad.png")
    image.quantize(colors=128).save(out, optimize=True)  # a few flat colours and their anti-aliasing
    print(out)


if __name__ == "__main__":
    main()
