"""Draw the default key maps (docs/keymaps.png) from ``teachers.keyboard.default_keymap``.

    python docs/make_keymap_figure.py
"""

from __future__ import annotations

from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from teachers.keyboard import CONTROL_KEYS, default_keymap

ENVS = (("pendulum", 1, "Pendulum"), ("cartpole", 1, "Cart-Pole"), ("lunarlander", 2, "Lunar Lander"))
ARROWS = {"up": (1, 0), "left": (0, 1), "down": (1, 1), "right": (2, 1)}
GLYPH = {"up": "↑", "down": "↓", "left": "←", "right": "→"}
KEY, GAP, PANEL_W, PANEL_H = 58, 8, 460, 400


def font(size: int) -> ImageFont.ImageFont:
    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default()


def main() -> None:
    image = Image.new("RGB", (PANEL_W * len(ENVS), PANEL_H + 60), (30, 30, 30))
    draw = ImageDraw.Draw(image)
    title, label, small = font(22), font(26), font(15)
    for i, (name, dims, pretty) in enumerate(ENVS):
        keymap = default_keymap(name, dims)
        x0 = i * PANEL_W + 20
        draw.text((x0, 14), pretty, fill=(240, 240, 240), font=title)
        cluster_x, cluster_y = x0 + 110, 60
        for key, (col, row) in ARROWS.items():
            x, y = cluster_x + col * (KEY + GAP), cluster_y + row * (KEY + GAP)
            bound = key in keymap.bindings
            fill = (70, 130, 180) if bound else (60, 60, 60)
            draw.rounded_rectangle((x, y, x + KEY, y + KEY), radius=8, fill=fill, outline=(200, 200, 200))
            draw.text((x + KEY / 2, y + KEY / 2), GLYPH[key], fill=(255, 255, 255), font=label, anchor="mm")
        y = cluster_y + 2 * (KEY + GAP) + 14
        for key, meaning in keymap.meanings.items():
            dim, sign = keymap.bindings[key]
            draw.text((x0, y), f"{GLYPH.get(key, key)}  {meaning}", fill=(230, 230, 230), font=small)
            draw.text((x0 + 20, y + 18), f"action {dim}, {'+1 (more)' if sign > 0 else '−1 (less)'}",
                      fill=(150, 150, 150), font=small)
            y += 42
    controls = "   ·   ".join(f"{key}: {what}" for key, what in CONTROL_KEYS.items())
    draw.text((20, PANEL_H + 20), f"every task:   {controls}   ·   hold a key to keep correcting",
              fill=(200, 200, 120), font=small)
    out = Path(__file__).with_name("keymaps.png")
    image.save(out, optimize=True)
    print(out)


if __name__ == "__main__":
    main()
