"""Builds the cut-out layers in assets/cutouts/ from scikit-image's bundled sample images.

Run once (the results are committed):
    pip download scikit-image --no-deps -d /tmp/sk && unzip -o /tmp/sk/*.whl 'skimage/data/*' -d /tmp/sk
    python3 tools/make_cutouts.py /tmp/sk/skimage/data
Needs numpy and pillow. The masks come from simple image processing written here (thresholds,
flood fill from the border, connected components), so every step is reproducible.
"""
import sys
from collections import deque

import numpy as np
from PIL import Image

src = sys.argv[1]
out = "assets/cutouts"


def components(mask):
    """4-connected components of a boolean mask: list of (ys, xs) arrays, largest first."""
    h, w = mask.shape
    label = np.full(mask.shape, -1, dtype=np.int32)
    comps = []
    for y0, x0 in zip(*np.nonzero(mask)):
        if label[y0, x0] >= 0:
            continue
        q = deque([(y0, x0)])
        label[y0, x0] = len(comps)
        ys, xs = [], []
        while q:
            y, x = q.popleft()
            ys.append(y)
            xs.append(x)
            for yy, xx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
                if 0 <= yy < h and 0 <= xx < w and mask[yy, xx] and label[yy, xx] < 0:
                    label[yy, xx] = len(comps)
                    q.append((yy, xx))
        comps.append((np.array(ys), np.array(xs)))
    comps.sort(key=lambda c: -len(c[0]))
    return comps


def fill_holes(mask):
    """Pixels not reachable from the border through background are foreground."""
    outside = np.zeros_like(mask)
    bg = ~mask
    h, w = mask.shape
    q = deque()
    for y in range(h):
        for x in (0, w - 1):
            if bg[y, x] and not outside[y, x]:
                outside[y, x] = True
                q.append((y, x))
    for x in range(w):
        for y in (0, h - 1):
            if bg[y, x] and not outside[y, x]:
                outside[y, x] = True
                q.append((y, x))
    while q:
        y, x = q.popleft()
        for yy, xx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= yy < h and 0 <= xx < w and bg[yy, xx] and not outside[yy, xx]:
                outside[yy, xx] = True
                q.append((yy, xx))
    return ~outside


def save_rgba(rgb, mask, path, pad=2):
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, mask.shape[0])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, mask.shape[1])
    rgba = np.dstack([rgb[y0:y1, x0:x1], (mask[y0:y1, x0:x1] * 255).astype(np.uint8)])
    Image.fromarray(rgba, "RGBA").save(path, optimize=True)


# Coins: Greek coins on a dark cloth. Threshold, keep blobs whose bounding box is nearly square
# (the lit cloth at the top is not), and cut each coin as the ellipse inscribed in its blob's box:
# the coins are discs, and a thresholded blob loses their darker patches.
coins = np.array(Image.open(f"{src}/coins.png").convert("L"))
blobs = []
for ys, xs in components(coins > 105):
    hh, ww = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
    if len(ys) > 400 and 0.8 < hh / ww < 1.25:
        blobs.append((ys, xs))
blobs = blobs[:12]
blobs.sort(key=lambda c: (round(c[0].mean() / 60), c[1].mean()))  # reading order
rgb = np.dstack([coins] * 3)
gy, gx = np.mgrid[0 : coins.shape[0], 0 : coins.shape[1]]
for i, (ys, xs) in enumerate(blobs):
    cy, cx = (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2
    ry, rx = (ys.max() - ys.min() + 1) / 2, (xs.max() - xs.min() + 1) / 2
    disc = ((gy - cy) / ry) ** 2 + ((gx - cx) / rx) ** 2 <= 1.0
    save_rgba(rgb, disc, f"{out}/coin_{i:02}.png")

# The scikit-image logo: a disc on white; everything not connected to the white border.
logo = Image.open(f"{src}/logo.png").convert("RGB").resize((250, 250), Image.LANCZOS)
logo = np.array(logo)
near_white = logo.min(axis=2) > 235
save_rgba(logo, fill_holes(~near_white), f"{out}/logo.png")

# Chelsea the cat: an elliptical cut-out of the face.
cat = np.array(Image.open(f"{src}/chelsea.png").convert("RGB"))
h, w = cat.shape[:2]
yy, xx = np.mgrid[0:h, 0:w]
face = ((xx - 250) / 120.0) ** 2 + ((yy - 130) / 110.0) ** 2 <= 1.0
save_rgba(cat, face, f"{out}/chelsea_face.png")
