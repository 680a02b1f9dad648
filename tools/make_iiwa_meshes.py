"""Generate the visual meshes of the KUKA LBR iiwa 14 R820: assets/iiwa14/meshes/link_0.obj ... link_7.obj and the
three-colour palette texture they are painted with (palette.png).

Run: python tools/make_iiwa_meshes.py [--out DIR]        (default: assets/iiwa14/meshes; the output is deterministic)

Every mesh is drawn in its link's frame (the frames of assets/iiwa14/iiwa14.xml, i.e. the public kinematic chain of
shared/FACTS.md), from closed parts concatenated into one OBJ per link:
- link 0, the base: a lathe (foot plate, drum, top ring), a rounded connector block at the back (a convex hull) and
  two connector plugs (trimesh cylinders);
- links 1 to 6, the housings between a roll joint (A1, A3, A5, A7: a round face) and the next pitch joint (A2, A4, A6:
  a drum around that axis): a loft of superellipse sections, a circle at the roll face blending into the half of the
  pitch joint's drum on the link's side of the joint plane. The odd links lean to one side of the pitch joint and
  the even links to the other, as the real arm's housings do, so that the two halves of each pitch joint meet face
  to face. On the outer face of each half drum a grey cover with a dark hub; a grey band at the roll joints;
- link 7, the media flange: a lathe.
Each part is a closed shell. No boolean union is done (trimesh's engine, manifold3d, is not installed here), so the
parts of a link intersect; the concatenation is still closed (every edge has two faces: trimesh's is_watertight).

Colours: each face's texture coordinate picks one of the palette's three colours (orange, grey, dark), so each link
is one mesh and one geom with one material.
"""

from __future__ import annotations

import argparse
import struct
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import trimesh.convex

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "assets" / "iiwa14" / "meshes"

# The palette: the colours of the primitive model's materials (iiwa_orange, iiwa_grey, iiwa_dark) as 8-bit sRGB.
ORANGE, GREY, DARK = 0, 1, 2
PALETTE = ((245, 107, 13), (184, 186, 191), (41, 41, 43))
SWATCH = 4  # pixels per colour: the texture is 12 x 4, each face samples the middle of its colour's swatch

SEGMENTS = 48  # points around each section (housings, lathes and cylinders)
DIGITS = 5  # vertex coordinates in the OBJ files: 10 micrometres


@dataclass
class Part:
    vertices: np.ndarray  # (n, 3) float
    faces: np.ndarray  # (m, 3) int, counter-clockwise seen from outside
    colours: np.ndarray  # (m,) int, palette index per face


def _part(mesh: trimesh.Trimesh, colour: int) -> Part:
    return Part(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64),
                np.full(len(mesh.faces), colour, dtype=np.int64))


def _transformed(part: Part, matrix: np.ndarray) -> Part:
    vertices = part.vertices @ matrix[:3, :3].T + matrix[:3, 3]
    faces = part.faces if np.linalg.det(matrix[:3, :3]) > 0 else part.faces[:, ::-1]
    return Part(vertices, faces, part.colours)


def _pose(rotation=np.eye(3), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = translation
    return matrix


# ----------------------------------------------------------------------------------------------- building blocks
def ring_shell(rings: np.ndarray, bottom: np.ndarray, top: np.ndarray, band_colours, bottom_colour: int,
               top_colour: int) -> Part:
    """A closed shell through `rings` (k, n, 3), each ring counter-clockwise about the shell's axis seen from the
    top; fans close it to the points `bottom` and `top`. `band_colours[j]` paints the faces between rings j, j+1."""
    k, n, _ = rings.shape
    vertices = np.vstack([rings.reshape(-1, 3), bottom[None], top[None]])
    i = np.arange(n)
    j = (i + 1) % n
    faces, colours = [], []
    for level in range(k - 1):
        a, b = level * n + i, level * n + j
        c, d = (level + 1) * n + j, (level + 1) * n + i
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
        colours.append(np.full(2 * n, band_colours[level]))
    bottom_index, top_index = k * n, k * n + 1
    faces.append(np.stack([np.full(n, bottom_index), j, i], 1))
    faces.append(np.stack([np.full(n, top_index), (k - 1) * n + i, (k - 1) * n + j], 1))
    colours += [np.full(n, bottom_colour), np.full(n, top_colour)]
    return Part(vertices, np.vstack(faces).astype(np.int64), np.concatenate(colours).astype(np.int64))


def lathe(profile, colours, segments: int = SEGMENTS) -> Part:
    """A solid of revolution about z: `profile` is [(r, z), ...] from the bottom centre (r = 0) to the top centre
    (r = 0); `colours[j]` paints the surface from profile point j to j + 1."""
    profile = np.asarray(profile, dtype=float)
    assert profile[0, 0] == 0 and profile[-1, 0] == 0 and len(colours) == len(profile) - 1
    theta = 2 * np.pi * np.arange(segments) / segments
    rings = np.stack([np.stack([r * np.cos(theta), r * np.sin(theta), np.full(segments, z)], 1)
                      for r, z in profile[1:-1]])
    return ring_shell(rings, np.array([0, 0, profile[0, 1]]), np.array([0, 0, profile[-1, 1]]), colours[1:-1],
                      colours[0], colours[-1])


def arc(centre, radius, start_deg, stop_deg, steps):
    """Points (r, z) of a circular arc in the profile plane, both ends included."""
    angles = np.deg2rad(np.linspace(start_deg, stop_deg, steps + 1))
    return [(centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)) for t in angles]


def cylinder(radius: float, start, stop, colour: int, segments: int = SEGMENTS) -> Part:
    """A closed trimesh cylinder from point `start` to point `stop`."""
    return _part(trimesh.creation.cylinder(radius=radius, segment=np.array([start, stop], dtype=float),
                                           sections=segments), colour)


def _smootherstep(v):
    v = np.clip(v, 0.0, 1.0)
    return v * v * v * (v * (6 * v - 15) + 10)


def _signed_power(value, exponent):
    return np.sign(value) * np.abs(value) ** exponent


def housing(height: float, drum_radius: float, drum_width: float, roll_radius: float, *, overlap: float = 0.0,
            lean_end: float | None = None, waist: float = 0.05, squareness: float = 5.0, column_rings: int = 26, drum_rings: int = 18,
            segments: int = SEGMENTS) -> Part:
    """One link's housing in its own frame (x', y', z'): the roll joint's round face (radius `roll_radius`, centred
    on the z' axis) at z' = 0, the pitch joint's axis along y' at z' = `height`. The housing ends in the link's part
    of the pitch joint's drum (radius `drum_radius`): from y' = -`overlap` (past the joint's middle plane y' = 0,
    into the other link's part) out to y' = `drum_width` on the link's side.

    Sections at constant z' are superellipses |x/a|^p + |(y - c)/b|^p = 1: a circle (p = 2) at the roll face,
    squarer (p = `squareness`) towards the drum, whose flat faces are then the joint face and the outer cover.
    Seen along y' the housing is a column with a round top (the drum); seen along x' it leans from the roll axis
    to its side of the joint, up to z' = `lean_end` (by default where the drum begins); it is `waist` (a fraction)
    slimmer halfway up."""
    if lean_end is None:
        lean_end = height - drum_radius
    lean_rings = max(10, int(round(column_rings * lean_end / height)))
    z_column = np.linspace(0.0, lean_end, lean_rings + 1)
    if lean_end < height:
        z_column = np.concatenate([z_column, np.linspace(lean_end, height, max(2, column_rings - lean_rings) + 1)[1:]])
    t_max = np.arccos(0.003 / drum_radius)  # the last section is 6 mm wide, closed by a flat fan
    t = np.linspace(0.0, t_max, drum_rings + 1)[1:]
    z = np.concatenate([z_column, height + drum_radius * np.sin(t)])
    u = np.clip(z / height, 0.0, 1.0)
    slim = 1.0 - waist * np.sin(np.pi * u) ** 2
    half_x = np.where(z <= height, (roll_radius + (drum_radius - roll_radius) * _smootherstep(u)) * slim,
                      drum_radius * np.cos(np.concatenate([np.zeros(len(z_column)), t])))
    s = _smootherstep(z / lean_end)
    low = -roll_radius + (roll_radius - overlap) * s  # the section's y' extent: [-r, r] at the roll face,
    high = roll_radius + (drum_width - roll_radius) * s  # [-overlap, drum_width] at the drum
    centre_y = 0.5 * (low + high)
    half_y = 0.5 * (high - low) * slim
    power = 2.0 + (squareness - 2.0) * s
    theta = 2 * np.pi * np.arange(segments) / segments
    rings = np.empty((len(z), segments, 3))
    for level in range(len(z)):
        e = 2.0 / power[level]
        rings[level, :, 0] = half_x[level] * _signed_power(np.cos(theta), e)
        rings[level, :, 1] = centre_y[level] + half_y[level] * _signed_power(np.sin(theta), e)
        rings[level, :, 2] = z[level]
    top = np.array([0.0, centre_y[-1], z[-1]])
    return ring_shell(rings, np.zeros(3), top, [ORANGE] * (len(z) - 1), ORANGE, ORANGE)


def pitch_cover(height: float, drum_radius: float, drum_width: float) -> list[Part]:
    """The grey cover with its dark hub on the outer face (y' = drum_width) of a drum."""
    return [cylinder(0.76 * drum_radius, [0, drum_width - 0.006, height], [0, drum_width + 0.0015, height], GREY),
            cylinder(0.34 * drum_radius, [0, drum_width - 0.004, height], [0, drum_width + 0.0028, height], DARK)]


def link_housing(height, drum, roll_radius, *, child=False, roll_band=False, **kw) -> list[Part]:
    """A housing with its pitch cover; `drum` = (radius, width, overlap) of the pitch joint. The two links of a
    pitch joint overlap across its middle plane; the child's drum is 2.5 mm smaller, so that the parent's drum
    surface shows there (no coincident surfaces) and the joint reads as a lip. `roll_band`: a grey band at the
    roll face."""
    radius, width, overlap = drum
    if child:
        radius -= 0.0025
    parts = [housing(height, radius, width, roll_radius, overlap=overlap, **kw)]
    parts += pitch_cover(height, radius, width)
    if roll_band:
        parts.append(cylinder(roll_radius + 0.002, [0, 0, 0.0015], [0, 0, 0.0135], GREY))
    return parts


# ------------------------------------------------------------------------------------------------------ the links
# Housing dimensions (m): roll face to pitch axis (the FACTS.md offsets), drum radius, half-drum width, roll face
# radius; sized like the primitive model (A2 drum 0.074 m, A4 0.070 m, A6 0.064 m; columns 0.072 to 0.056 m).
A1_RADIUS, A3_RADIUS, A5_RADIUS, A7_RADIUS = 0.078, 0.072, 0.066, 0.058
# Pitch joints' drums: (radius, width on the link's side, overlap past the middle plane).
A2_DRUM, A4_DRUM, A6_DRUM = (0.075, 0.085, 0.040), (0.070, 0.080, 0.038), (0.064, 0.072, 0.034)

# From a housing's frame (x', y', z') to its link's frame. Odd links: z' is the link's z (the roll axis), the pitch
# axis is the link's y, the housing on the -y side for link 1 and the +y side for links 3 and 5. Even links: the drum
# at the origin about the link's z, the roll face at y = offset, z' = offset - y, the housing on the link's +z side.
ROT_Z_180 = np.diag([-1.0, -1.0, 1.0])
EVEN_LINK = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _even(parts, offset):
    return [_transformed(p, _pose(EVEN_LINK, (0.0, offset, 0.0))) for p in parts]


def link_0() -> list[Part]:
    """The base: foot plate, drum, the A1 ring (dark) up to the A1 face at z = 0.1575; connector block at -x."""
    profile = [(0, 0), (0.112, 0), (0.112, 0.016), (0.106, 0.022), (0.092, 0.022), (0.092, 0.128)]
    profile += arc((0.080, 0.128), 0.012, 0, 90, 4)[1:]  # the drum's rounded shoulder, to (0.080, 0.140)
    profile += [(0.080, 0.1575), (0, 0.1575)]
    colours = [DARK, DARK, DARK, DARK, GREY] + [GREY] * 4 + [DARK, DARK]
    parts = [lathe(profile, colours)]
    theta = 2 * np.pi * np.arange(16) / 16
    corners = [np.stack([x + 0.010 * np.cos(theta), y + 0.010 * np.sin(theta), np.full(16, z)], 1)
               for x in (-0.142, -0.082) for y in (-0.036, 0.036) for z in (0.022, 0.100)]
    block = trimesh.convex.convex_hull(np.vstack(corners))  # a box with rounded vertical edges
    parts.append(_part(block, GREY))
    for y in (-0.02, 0.02):
        parts.append(cylinder(0.011, [-0.150, y, 0.062], [-0.146, y, 0.062], DARK, segments=24))
    return parts


def link_1() -> list[Part]:
    parts = link_housing(0.2025, A2_DRUM, A1_RADIUS, roll_band=True)
    return [_transformed(p, _pose(ROT_Z_180)) for p in parts]


def link_2() -> list[Part]:
    return _even(link_housing(0.2045, A2_DRUM, A3_RADIUS, child=True, roll_band=True), 0.2045)


def link_3() -> list[Part]:
    return link_housing(0.2155, A4_DRUM, A3_RADIUS)


def link_4() -> list[Part]:
    return _even(link_housing(0.1845, A4_DRUM, A5_RADIUS, child=True, roll_band=True), 0.1845)


def link_5() -> list[Part]:
    return link_housing(0.2155, A6_DRUM, A5_RADIUS)


def link_6() -> list[Part]:
    # The wrist: a short neck from A7 to the A6 drum, leaning all the way to the axis; no band at A7 (the flange
    # below is grey).
    return _even(link_housing(0.081, A6_DRUM, A7_RADIUS, child=True, waist=0.0, lean_end=0.081), 0.081)


def link_7() -> list[Part]:
    """The media flange: a grey disc, a dark ring, the grey flange face at z = 0.045 (the `flange` site)."""
    profile = [(0, 0), (0.050, 0), (0.050, 0.026)]
    profile += arc((0.046, 0.026), 0.004, 0, 90, 3)[1:]  # to (0.046, 0.030)
    profile += [(0.041, 0.030), (0.041, 0.045), (0.0315, 0.045), (0, 0.045)]
    colours = [GREY, GREY] + [GREY] * 3 + [GREY, DARK, DARK, GREY]
    return [lathe(profile, colours)]


LINKS = (link_0, link_1, link_2, link_3, link_4, link_5, link_6, link_7)


# ---------------------------------------------------------------------------------------------------------- output
def concatenate(parts: list[Part]) -> Part:
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Part(np.vstack([p.vertices for p in parts]),
                np.vstack([p.faces + o for p, o in zip(parts, offsets)]),
                np.concatenate([p.colours for p in parts]))


def check(name: str, parts: list[Part]) -> None:
    """Each part closed and outward; fails loudly otherwise."""
    for index, part in enumerate(parts):
        mesh = trimesh.Trimesh(part.vertices, part.faces, process=True)
        if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
            raise RuntimeError(f"{name}: part {index} is not a closed outward shell")


def obj_text(name: str, mesh: Part) -> str:
    swatches = len(PALETTE)
    lines = [f"# {name}: KUKA LBR iiwa 14 R820 visual mesh (link frame, metres), generated by "
             "tools/make_iiwa_meshes.py; Apache-2.0",
             f"# {len(mesh.vertices)} vertices, {len(mesh.faces)} faces; texture coordinates pick the colours of "
             "palette.png (orange, grey, dark)"]
    lines += [f"vt {(k + 0.5) / swatches:.5f} 0.50000" for k in range(swatches)]
    vertices = np.round(mesh.vertices, DIGITS) + 0.0  # + 0.0: no "-0.00000"
    lines += [f"v {x:.{DIGITS}f} {y:.{DIGITS}f} {z:.{DIGITS}f}" for x, y, z in vertices]
    for (a, b, c), colour in zip(mesh.faces + 1, mesh.colours + 1):
        lines.append(f"f {a}/{colour} {b}/{colour} {c}/{colour}")
    return "\n".join(lines) + "\n"


def palette_png() -> bytes:
    """The palette as an 8-bit RGB PNG (len(PALETTE) * SWATCH x SWATCH pixels), written by hand: same bytes always."""
    width, height = len(PALETTE) * SWATCH, SWATCH
    row = b"".join(bytes(colour) * SWATCH for colour in PALETTE)
    raw = b"".join(b"\x00" + row for _ in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")


def generate(out: Path) -> list[tuple[Path, int]]:
    """Write the eight OBJ files and palette.png to `out`; returns (path, faces) for each (0 for the PNG)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for index, build in enumerate(LINKS):
        name = f"link_{index}"
        parts = build()
        check(name, parts)
        mesh = concatenate(parts)
        path = out / f"{name}.obj"
        path.write_bytes(obj_text(name, mesh).encode("ascii"))
        written.append((path, len(mesh.faces)))
    path = out / "palette.png"
    path.write_bytes(palette_png())
    written.append((path, 0))
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: %(default)s)")
    args = parser.parse_args(argv)
    total = 0
    for path, faces in generate(Path(args.out)):
        size = path.stat().st_size
        total += size
        print(f"{path}  {size / 1024:7.1f} KiB" + (f"  {faces} faces" if faces else ""))
    print(f"total {total / 1024:.1f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
