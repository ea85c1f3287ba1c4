"""Offscreen pictures: a shaded mesh coloured per vertex, and per-frame error curves.

Everything draws into a :class:`matplotlib.figure.Figure` on the Agg canvas
(never pyplot, never the global backend), so it runs headless, in threads and
beside a notebook's own backend. matplotlib is imported on first use.

The mesh view is a simple orthographic camera: the stage's up axis (``"Y"``
or ``"Z"``) points up on screen and the camera looks at the side of the mesh
(along the horizontal axis of least extent, turned by ``azimuth`` and raised
by ``elevation`` degrees). Triangles are drawn back to front (painter's
algorithm) with two-sided Lambert shading of smooth vertex normals and
per-vertex colours interpolated across each triangle (Gouraud).

Picture sizes are exact: ``size=(width, height)`` in pixels is the size of
the PNG written.

Functions on arrays:

* :func:`render_mesh_panels` - one or more panels of the same mesh, each with
  its own per-vertex colours (error heat map, dominant bone, ...), joints and
  bones drawn on top where given.
* :func:`render_error_and_bones` - the two panels ``warpskin evaluate --render``
  draws: per-vertex error with a colour bar, and the dominant bone.
* :func:`plot_frame_curves` - E_RMS (or any value) per time code, one line per series.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Default picture size in pixels (width, height).
DEFAULT_SIZE: tuple[int, int] = (1600, 800)

#: Inches of the shorter side of a landscape 2:1 picture: text scales with the picture.
_SCALE_INCHES = 4.0

#: Colours of the error heat map, small to large: clay grey, then orange to dark red,
#: so that a good fit reads as a plain shaded model and errors stand out.
ERROR_COLORS: tuple[str, ...] = ("#e6e6e6", "#fdd49e", "#fc8d59", "#d7301f", "#7f0000")


def error_colormap():
    """The matplotlib colormap of :data:`ERROR_COLORS`."""
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("warpskin_error", ERROR_COLORS)

#: Smallest top of the default error colour scale (E_RMS units): errors below
#: it are negligible (1e-5 of the diagonal), and stretching float noise over
#: the whole scale would make a perfect fit look bad.
MIN_ERROR_SCALE = 0.01

#: Background of every picture.
BACKGROUND = "white"


def parse_size(text: str) -> tuple[int, int]:
    """``"1600x800"`` -> ``(1600, 800)``.

    Raises:
        ValueError: not ``WIDTHxHEIGHT`` with both between 128 and 8192.
    """
    parts = str(text).lower().replace("*", "x").split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"size must be WIDTHxHEIGHT in pixels (like 1600x800), got {text!r}") from None
    if not (128 <= width <= 8192 and 128 <= height <= 8192):
        raise ValueError(f"size must be between 128 and 8192 pixels each way, got {width}x{height}")
    return width, height


# ---------------------------------------------------------------------- camera


def view_basis(points: np.ndarray, up_axis: str = "Y", azimuth: float = 30.0, elevation: float = 15.0) -> np.ndarray:
    """Rows ``(right, up, forward)`` of an orthographic camera looking at the side of ``points``.

    Args:
        points: the mesh, shape [vertex_count, 3].
        up_axis: ``"Y"`` or ``"Z"``: the world axis shown pointing up.
        azimuth: degrees the camera turns about the up axis from the side view.
        elevation: degrees the camera looks down from the horizontal.

    Returns:
        shape [3, 3]: screen x, screen y and depth (larger is farther) directions.
    """
    up_index = 2 if str(up_axis).upper() == "Z" else 1
    up = np.eye(3)[up_index]
    horizontal = [a for a in range(3) if a != up_index]
    extent = np.ptp(np.asarray(points, dtype=np.float64), axis=0) if len(points) else np.ones(3)
    # Look along the thinner horizontal axis: the broad side faces the camera.
    side = horizontal[int(np.argmin(extent[horizontal]))]
    forward = -np.eye(3)[side]
    if up_index == 2:
        forward = -forward  # the view a Y-up stage gets, once turned Z-up (+90 degrees about X)
    a, e = np.radians(azimuth), np.radians(elevation)
    right = np.cross(forward, up)
    forward = np.cos(a) * forward + np.sin(a) * right  # turn about up
    right = np.cross(forward, up)
    forward = np.cos(e) * forward - np.sin(e) * up  # look down
    right /= np.linalg.norm(right)
    forward /= np.linalg.norm(forward)
    screen_up = np.cross(right, forward)
    return np.stack([right, screen_up, forward])


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, shape [vertex_count, 3] (zero for unused vertices)."""
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    face = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    normals = np.zeros_like(p)
    for k in range(3):
        np.add.at(normals, tri[:, k], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def shade(colors: np.ndarray, normals: np.ndarray, basis: np.ndarray, ambient: float = 0.42) -> np.ndarray:
    """Two-sided Lambert shading of RGB(A) colours by a light over the viewer's left shoulder.

    Args:
        colors: shape [n, 3] or [n, 4] in 0..1.
        normals: unit normals, shape [n, 3], world space.
        basis: the camera of :func:`view_basis`.
        ambient: the light level of a surface seen edge-on.

    Returns:
        shaded RGBA, shape [n, 4].
    """
    light = basis.T @ np.array([-0.45, 0.55, -0.70])  # camera space -> world: from upper left, towards the viewer
    light /= np.linalg.norm(light)
    lambert = np.abs(normals @ light)
    level = ambient + (1.0 - ambient) * lambert
    rgba = np.ones((colors.shape[0], 4))
    rgba[:, : colors.shape[1]] = colors
    rgba[:, :3] *= level[:, None]
    return np.clip(rgba, 0.0, 1.0)


# ------------------------------------------------------------------- drawing


@dataclass
class Panel:
    """One view of the mesh.

    Attributes:
        colors: per-vertex RGB(A) in 0..1, shape [vertex_count, 3 or 4].
        title: text above the panel.
        joints: joint positions to draw as dots, shape [joint_count, 3] (world), or None.
        parents: parent of each joint (-1: root); bones are drawn parent -> child.
        colorbar: ``(colormap, vmin, vmax, label, extend)`` for a colour bar beside the panel, or None.
    """

    colors: np.ndarray
    title: str = ""
    joints: np.ndarray | None = None
    parents: np.ndarray | None = None
    colorbar: tuple | None = None


def _figure(size: tuple[int, int]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width, height = size
    dpi = min(width / 2.0, float(height)) / _SCALE_INCHES
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor=BACKGROUND)
    FigureCanvasAgg(fig)
    return fig, dpi


def _save(fig, path: str | os.PathLike, size: tuple[int, int], dpi: float) -> Path:
    """Write the PNG (exactly ``size`` pixels) atomically."""
    from .io.atomic import atomic_output

    out = Path(path)
    # Pixel sizes are width/dpi * dpi: guard the rounding by setting them in pixels.
    fig.set_size_inches(size[0] / dpi, size[1] / dpi)
    with atomic_output(out) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", facecolor=fig.get_facecolor())
    return out


def _gouraud_artist(corners: np.ndarray, colors: np.ndarray):
    """An artist drawing pre-sorted 2-D triangles [F, 3, 2] with per-corner RGBA [F, 3, 4]
    (Agg's Gouraud shader, as matplotlib's own TriMesh uses it), in the order given."""
    from matplotlib.artist import Artist

    class GouraudTriangles(Artist):
        def draw(self, renderer):
            if not self.get_visible() or len(corners) == 0:
                return
            gc = renderer.new_gc()
            self._set_gc_clip(gc)
            gc.set_linewidth(0)
            renderer.draw_gouraud_triangles(gc, corners, colors, self.get_transform().frozen())
            gc.restore()
            self.stale = False

    return GouraudTriangles()


def _draw_mesh(ax, xy: np.ndarray, depth: np.ndarray, triangles: np.ndarray, rgba: np.ndarray) -> None:
    """Draw triangles back to front, smooth-coloured; a flat underlay closes Gouraud seams."""
    from matplotlib.collections import PolyCollection

    if len(triangles) == 0:
        order = np.argsort(-depth, kind="stable")
        ax.scatter(xy[order, 0], xy[order, 1], c=rgba[order], s=4, linewidths=0)
        return
    order = np.argsort(-depth[triangles].mean(axis=1), kind="stable")
    tri = triangles[order]
    corners = xy[tri]  # [F, 3, 2]
    colors = rgba[tri]  # [F, 3, 4]
    # Flat faces with a hairline edge of their own colour underneath hide the
    # sub-pixel cracks Agg leaves between Gouraud triangles.
    flat = PolyCollection(
        corners, facecolors=colors.mean(axis=1), edgecolors=colors.mean(axis=1), linewidths=0.4, antialiaseds=False
    )
    ax.add_collection(flat, autolim=False)
    smooth = _gouraud_artist(corners, colors)
    smooth.set_transform(ax.transData)
    smooth.set_clip_path(ax.patch)
    smooth.set_zorder(flat.get_zorder() + 0.1)
    ax.add_artist(smooth)


def _draw_skeleton(ax, joints2d: np.ndarray, parents: np.ndarray | None, scale: float) -> None:
    from matplotlib.collections import LineCollection

    if parents is not None and len(parents) == len(joints2d):
        pairs = [(int(p), j) for j, p in enumerate(parents) if 0 <= int(p) < len(joints2d)]
        if pairs:
            segments = np.stack([[joints2d[p], joints2d[c]] for p, c in pairs])
            # A white line with a dark outline reads on every bone colour.
            for color, width, z in (("black", 2.6, 5), ("white", 1.2, 6)):
                ax.add_collection(
                    LineCollection(segments, colors=color, linewidths=width * scale, zorder=z, capstyle="round")
                )
    ax.scatter(
        joints2d[:, 0], joints2d[:, 1], s=(5.0 * scale) ** 2, c="white", edgecolors="black",
        linewidths=0.9 * scale, zorder=7,
    )  # fmt: skip


def render_mesh_panels(
    path: str | os.PathLike,
    points: np.ndarray,
    triangles: np.ndarray,
    panels: Sequence[Panel],
    *,
    up_axis: str = "Y",
    size: tuple[int, int] = DEFAULT_SIZE,
    title: str | None = None,
    azimuth: float = 30.0,
    elevation: float = 15.0,
) -> Path:
    """Render the same mesh once per panel, side by side, to a PNG.

    Args:
        path: the PNG to write (written atomically).
        points: vertex positions, shape [vertex_count, 3] (the rest pose).
        triangles: vertex indices, shape [triangle_count, 3] (see
            :func:`warpskin.animation.triangulate`); empty draws points.
        panels: what each panel shows (colours, joints, colour bar).
        up_axis: ``"Y"`` or ``"Z"``, the stage's up axis.
        size: (width, height) of the PNG in pixels.
        title: a line across the top.
        azimuth, elevation: camera angles in degrees (see :func:`view_basis`).

    Returns:
        The path written.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    basis = view_basis(p, up_axis, azimuth, elevation)
    camera = p @ basis.T
    xy, depth = camera[:, :2], camera[:, 2]
    normals = vertex_normals(p, tri) if len(tri) else np.tile(-basis[2], (len(p), 1))

    fig, dpi = _figure(size)
    width, height = size
    fig_w, fig_h = width / dpi, height / dpi  # inches
    count = max(len(panels), 1)
    # Side by side on landscape pictures, stacked on portrait ones.
    columns, rows = (count, 1) if width >= height else (1, count)
    title_band = 0.38 if title else 0.06
    cell_w, cell_h = fig_w / columns, (fig_h - title_band) / rows
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    scale = max(dpi / 200.0, 0.5)  # line widths and dot sizes follow the picture size
    for k, panel in enumerate(panels):
        column, row = (k, 0) if columns > 1 else (0, k)
        bar_room = 0.85 if panel.colorbar else 0.0
        x0 = column * cell_w + 0.05
        y0 = fig_h - title_band - (row + 1) * cell_h + 0.05
        ax_w, ax_h = cell_w - 0.1 - bar_room, cell_h - 0.1 - (0.25 if panel.title else 0.0)
        ax = fig.add_axes((x0 / fig_w, y0 / fig_h, ax_w / fig_w, ax_h / fig_h))
        ax.set_facecolor(BACKGROUND)
        ax.set_axis_off()
        _fit(ax, lo, hi, ax_w, ax_h)
        colors = np.asarray(panel.colors, dtype=np.float64)
        _draw_mesh(ax, xy, depth, tri, shade(colors, normals, basis))
        if panel.joints is not None and len(panel.joints):
            joints2d = (np.asarray(panel.joints, dtype=np.float64) @ basis.T)[:, :2]
            _draw_skeleton(ax, joints2d, panel.parents, scale)
        if panel.title:
            ax.set_title(panel.title, fontsize=9, pad=4)
        if panel.colorbar:
            bar = (x0 + ax_w + 0.08, y0 + 0.15 * ax_h, 0.1, 0.7 * ax_h)
            _colorbar(fig, (bar[0] / fig_w, bar[1] / fig_h, bar[2] / fig_w, bar[3] / fig_h), *panel.colorbar)
    if title:
        fig.text(0.5, 1.0 - 0.1 / fig_h, title, ha="center", va="top", fontsize=10)
    return _save(fig, path, size, dpi)


def _fit(ax, lo: np.ndarray, hi: np.ndarray, width: float, height: float, margin: float = 0.03) -> None:
    """Limits that show [lo, hi] whole, centred, with one scale on both axes (an undistorted view).

    ``width`` and ``height`` are the axes' size on the figure (any one unit)."""
    span = np.maximum(hi - lo, 1e-12) * (1.0 + 2.0 * margin)
    per_unit = min(width / span[0], height / span[1])
    centre = (lo + hi) / 2.0
    half = np.array([width, height]) / per_unit / 2.0
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])


def _colorbar(fig, rect, cmap, vmin: float, vmax: float, label: str, extend: str = "neither") -> None:
    from matplotlib import cm, colors

    cax = fig.add_axes(rect)
    mappable = cm.ScalarMappable(norm=colors.Normalize(vmin, vmax), cmap=cmap)
    bar = fig.colorbar(mappable, cax=cax, extend=extend)
    bar.set_label(label, fontsize=8)
    bar.ax.tick_params(labelsize=7)
    bar.outline.set_linewidth(0.5)


def bone_colors(count: int) -> np.ndarray:
    """A qualitative palette of ``count`` RGB colours, neighbouring bone indices far apart in hue.

    tab10's hues first (grey last), then their lighter variants, then tab20b's,
    repeating past 40 bones.
    """
    from matplotlib import colormaps

    tab20 = colormaps["tab20"].colors
    tab20b = colormaps["tab20b"].colors
    # tab10's grey (tab20 14, 15) last: grey reads as "no bone".
    hues = (0, 2, 4, 6, 8, 10, 12, 16, 18)
    palette = [tab20[i] for i in hues] + [tab20[i + 1] for i in hues]
    palette += [tab20b[i] for i in (0, 4, 8, 12, 16, 2, 6, 10, 14, 18)]
    palette += [tab20b[i] for i in (1, 5, 9, 13, 17, 3, 7, 11, 15, 19)] + [tab20[14], tab20[15]]
    return np.array([palette[i % len(palette)] for i in range(count)], dtype=np.float64)[:, :3]


def error_colors(values: np.ndarray, vmax: float) -> np.ndarray:
    """Per-vertex RGB of an error heat map on ``[0, vmax]``."""
    top = vmax if vmax > 0 else 1.0
    return error_colormap()(np.clip(np.asarray(values, dtype=np.float64) / top, 0.0, 1.0))[:, :3]


def render_error_and_bones(
    path: str | os.PathLike,
    points: np.ndarray,
    triangles: np.ndarray,
    vertex_error: np.ndarray,
    dominant_bone: np.ndarray | None = None,
    *,
    bone_count: int | None = None,
    joints: np.ndarray | None = None,
    parents: np.ndarray | None = None,
    up_axis: str = "Y",
    size: tuple[int, int] = DEFAULT_SIZE,
    vmax: float | None = None,
    title: str | None = None,
    error_label: str = "per-vertex E_RMS",
) -> Path:
    """The picture of ``warpskin evaluate --render``: error heat map beside the dominant bones.

    Args:
        path: the PNG to write.
        points: the rest mesh, shape [vertex_count, 3].
        triangles: shape [triangle_count, 3].
        vertex_error: per-vertex error, shape [vertex_count] (E_RMS units).
        dominant_bone: the bone of each vertex's largest weight, shape
            [vertex_count]; None draws the heat map alone.
        bone_count: number of bones (palette size; default: the largest index + 1).
        joints: joint rest positions [joint_count, 3] drawn on the bone panel.
        parents: joint parents (-1: root); with any parent >= 0 the bones are
            drawn as segments too.
        up_axis: ``"Y"`` or ``"Z"``.
        size: (width, height) in pixels.
        vmax: top of the colour scale; default: the 99th percentile of the
            errors, at least :data:`MIN_ERROR_SCALE` (the bar shows an arrow
            where larger errors are clipped).
        title: a line across the top.
        error_label: the colour bar's label.

    Returns:
        The path written.
    """
    err = np.asarray(vertex_error, dtype=np.float64)
    top_value = float(err.max()) if err.size else 0.0
    if vmax is None:
        vmax = max(float(np.percentile(err, 99.0)) if err.size else 0.0, MIN_ERROR_SCALE)
    extend = "max" if top_value > vmax * (1 + 1e-9) else "neither"
    panels = [
        Panel(
            colors=error_colors(err, vmax),
            title="error (RMS over frames)",
            colorbar=(error_colormap(), 0.0, vmax, error_label, extend),
        )
    ]
    if dominant_bone is not None:
        bones = np.asarray(dominant_bone, dtype=np.int64)
        count = int(bone_count if bone_count is not None else (bones.max() + 1 if bones.size else 1))
        hierarchy = parents is not None and bool((np.asarray(parents) >= 0).any())
        panels.append(
            Panel(
                colors=bone_colors(count)[np.clip(bones, 0, count - 1)],
                title=f"dominant bone ({count} bones{', skeleton' if hierarchy else ''})",
                joints=joints if hierarchy else None,
                parents=parents if hierarchy else None,
            )
        )
    return render_mesh_panels(path, points, triangles, panels, up_axis=up_axis, size=size, title=title)


# -------------------------------------------------------------------- curves


def plot_frame_curves(
    path: str | os.PathLike,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    size: tuple[int, int] = DEFAULT_SIZE,
    title: str | None = None,
    ylabel: str = "E_RMS (1000 x RMS error / bbox diagonal)",
    xlabel: str = "time code",
    mark_worst: int = 3,
) -> Path:
    """Per-frame values (E_RMS by default) against time codes, one line per curve.

    Args:
        path: the PNG to write.
        curves: label -> (time codes [T], values [T]).
        size: (width, height) in pixels.
        title: the plot's title.
        ylabel, xlabel: axis labels.
        mark_worst: with a single curve, mark and label this many worst frames
            and draw its overall RMS as a dashed line.

    Returns:
        The path written.
    """
    fig, dpi = _figure(size)
    fig_w, fig_h = size[0] / dpi, size[1] / dpi  # inches
    left, bottom, right, top = 0.62, 0.45, 0.15, (0.42 if title else 0.15)
    ax = fig.add_axes((left / fig_w, bottom / fig_h, 1.0 - (left + right) / fig_w, 1.0 - (bottom + top) / fig_h))
    palette = bone_colors(max(len(curves), 1))
    ymax = 0.0
    for k, (label, (times, values)) in enumerate(curves.items()):
        t = np.asarray(times, dtype=np.float64)
        v = np.asarray(values, dtype=np.float64)
        marker = "o" if len(t) <= 60 else None
        ax.plot(t, v, color=palette[k], linewidth=1.4, label=label, marker=marker, markersize=2.5)
        ymax = max(ymax, float(v.max()) if v.size else 0.0)
        if len(curves) == 1 and v.size:
            overall = float(np.sqrt(np.mean(v**2)))
            ax.axhline(overall, color="0.35", linestyle="--", linewidth=0.9)
            ax.annotate(
                f"overall {overall:.3g}", (1.0, overall), xycoords=("axes fraction", "data"), xytext=(-2, 3),
                textcoords="offset points", ha="right", va="bottom", fontsize=7, color="0.3",
                bbox={"boxstyle": "square,pad=0.1", "facecolor": BACKGROUND, "edgecolor": "none"},
            )  # fmt: skip
            for i in np.argsort(-v, kind="stable")[:mark_worst]:
                ax.plot([t[i]], [v[i]], "o", color="#b2182b", markersize=4, zorder=5)
                ax.annotate(
                    f"{t[i]:g}", (t[i], v[i]), xytext=(3, 3), textcoords="offset points", fontsize=7, color="#b2182b"
                )
    ax.set_ylim(0.0, ymax * 1.12 if ymax > 0 else 1.0)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, linewidth=0.4, color="0.88")
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    if len(curves) > 1:
        ax.legend(fontsize=7, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path, size, dpi)


def png_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of a PNG file, read from its header."""
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"not a PNG file: {path}")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
