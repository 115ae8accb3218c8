"""Makes the hand-made depth map of the Figure 6 painting: assets/painting/starry_night_depth.png.

The paper's Figure 6 gives a painting (a Monet) "a single layer with depth" made by hand. This
script does the same for Van Gogh's *The Starry Night* (assets/painting/starry_night.jpg,
752x600, see assets/painting/README.md) with three pieces of geometry, all in the camera of the
painting (vision axes: x right, y down, z forward; focal length FOCAL pixels, principal point at
the image centre), in metres:

- the sky, above a ridge line traced by hand along the hills: a far plane at SKY_DEPTH;
- below the ridge, the ground: a horizontal plane CAMERA_HEIGHT below the camera, whose horizon is
  row HORIZON_ROW (depth FOCAL * CAMERA_HEIGHT / (y - HORIZON_ROW), the depth of a level ground
  plane), no farther than HILLS_DEPTH (the hills are a vertical plane at that depth);
- the cypress on the left, a polygon traced by hand around its flames: a vertical plane facing the
  camera at the depth of the ground at its foot (it stands on the bottom edge of the picture).

Run from the crate's root (stdlib only; the result is committed):
    python3 tools/make_painting_depth.py
It writes a 16-bit grey PNG of depth in millimetres: assets/figure6.ron reads it with
`kind: Depth, scale: 0.001`.
"""
import struct
import zlib

WIDTH, HEIGHT = 752, 600
FOCAL = 700.0
CAMERA_HEIGHT = 1.0
HORIZON_ROW = 400.0
HILLS_DEPTH = 30.0
SKY_DEPTH = 60.0

# The ridge of the hills, (x, y) pixel points left to right, linearly interpolated.
RIDGE = [(0, 430), (300, 390), (500, 370), (640, 330), (700, 305), (752, 300)]

# The cypress, (x, y) pixel points around its outline.
CYPRESS = [
    (155, 50), (170, 110), (185, 200), (200, 280), (225, 340), (260, 410), (300, 470),
    (340, 540), (355, 600), (100, 600), (98, 540), (108, 450), (118, 350), (128, 250),
    (140, 150),
]


def ridge_at(x):
    for (x0, y0), (x1, y1) in zip(RIDGE, RIDGE[1:]):
        if x0 <= x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return RIDGE[-1][1]


def inside(poly, x, y):
    """Even-odd rule: whether (x, y) is inside the polygon."""
    n, c = len(poly), False
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < x0 + (x1 - x0) * (y - y0) / (y1 - y0):
            c = not c
    return c


def ground(y):
    """Depth of the ground seen at pixel row centre y, no farther than the hills."""
    if y <= HORIZON_ROW:
        return HILLS_DEPTH
    return min(HILLS_DEPTH, FOCAL * CAMERA_HEIGHT / (y - HORIZON_ROW))


def depth(x, y):
    cx, cy = x + 0.5, y + 0.5
    foot = max(p[1] for p in CYPRESS)
    if inside(CYPRESS, cx, cy):
        return ground(foot - 0.5)
    if cy < ridge_at(cx):
        return SKY_DEPTH
    return ground(cy)


def png_gray16(path, w, h, rows):
    raw = b"".join(b"\x00" + struct.pack(">%dH" % w, *row) for row in rows)

    def chunk(kind, data):
        c = struct.pack(">I", len(data)) + kind + data
        return c + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 9)))
        f.write(chunk(b"IEND", b""))


rows = [[round(depth(x, y) * 1000.0) for x in range(WIDTH)] for y in range(HEIGHT)]
png_gray16("assets/painting/starry_night_depth.png", WIDTH, HEIGHT, rows)
print("wrote assets/painting/starry_night_depth.png")
