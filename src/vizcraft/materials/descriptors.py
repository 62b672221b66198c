"""Light-field style shape descriptors of parts and whole objects (thesis section 6.2, Chen et al. 2003).

A shape (part or object) is seen from :data:`N_VIEWS` = 10 directions around it in its PCA
frame (the 20 vertices of a regular dodecahedron, one per antipodal pair: an orthographic
silhouette and the one from the opposite side are mirror images with the same descriptor).
Each silhouette is rasterised by :func:`rasterize_silhouettes` (vectorised numpy, no OpenGL)
into a ``res x res`` binary image, centred and scaled so that the projected shape fills the
unit disk. Per silhouette we keep

* 35 Zernike moment magnitudes (orders n = 1..10, 0 <= m <= n, n - m even), normalised by the
  silhouette's area (region shape), from a precomputed basis: one matrix product per batch;
* 10 contour Fourier magnitudes ``|F_1..F_10| / |F_0|`` of the centroid-distance signature
  (outer radius in 64 angular bins).

The part descriptor appends the part's three PCA extents (range of its vertices along its
principal axes) measured after the *object* has been scaled to unit bounding-box diagonal,
times :data:`EXTENT_WEIGHT` (the light-field part is scale-free; the thesis adds the extents
because size matters for materials). The object descriptor appends the object's part count
(times :data:`PART_COUNT_WEIGHT`, on a log scale; see :func:`object_descriptor`).
Distances between descriptors are L1.
"""

from __future__ import annotations

from functools import lru_cache
from math import factorial

import numpy as np
from ..geometry.frames import pca_frame
from ..parallel import available_cores, single_blas_thread, thread_map

N_VIEWS = 10
RESOLUTION = 64
ZERNIKE_ORDER = 10
N_FOURIER = 10
N_ANGLE_BINS = 64
EXTENT_WEIGHT = 10.0
"""Weight of the three PCA extents (fractions of the object diagonal) in the L1 distance:
a part 10 % of the diagonal longer than another adds 1.0, about the light-field distance of
two clearly different silhouette sets (measured on procedural parts)."""
PART_COUNT_WEIGHT = 2.0
"""Weight of ``log2(part count)`` in the object descriptor: doubling the part count adds 2."""
IMAGE_CHUNK = 128
"""Silhouettes rasterised and described together by :func:`light_fields`."""


@lru_cache(maxsize=None)
def view_directions() -> np.ndarray:
    """(10, 3) unit view directions: one per antipodal pair of dodecahedron vertices."""
    phi = (1.0 + 5 ** 0.5) / 2.0
    verts = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    for a in (-1, 1):
        for b in (-1, 1):
            verts += [(0, a / phi, b * phi), (a / phi, b * phi, 0), (a * phi, 0, b / phi)]
    v = np.asarray(verts, float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    keep = []
    for d in v:  # one of each antipodal pair: the first non-zero coordinate positive
        nz = d[np.abs(d) > 1e-9][0]
        if nz > 0:
            keep.append(d)
    out = np.asarray(keep)
    assert out.shape == (N_VIEWS, 3)
    return out


@lru_cache(maxsize=None)
def _view_bases() -> np.ndarray:
    """(10, 2, 3) orthonormal image axes (u, v) perpendicular to each view direction."""
    dirs = view_directions()
    bases = np.zeros((len(dirs), 2, 3))
    for k, d in enumerate(dirs):
        helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(helper, d)
        u /= np.linalg.norm(u)
        bases[k, 0] = u
        bases[k, 1] = np.cross(d, u)
    return bases


def rasterize_silhouettes(tri2d: np.ndarray, res: int = RESOLUTION, max_block: int = 1 << 22) -> np.ndarray:
    """Binary silhouettes of 2D triangle sets, one image per view, fully vectorised.

    Parameters
    ----------
    tri2d : (V, T, 3, 2) float
        Triangle corners in pixel coordinates (x right, y down; pixel (c, r) covers
        ``[c, c+1) x [r, r+1)``), V views of the same T triangles.
    res : int
        Image side in pixels.

    Returns
    -------
    (V, res, res) bool; see :func:`rasterize_triangles`.
    """
    tri2d = np.asarray(tri2d, dtype=np.float64)
    n_views, n_tri = tri2d.shape[:2]
    image_of = np.repeat(np.arange(n_views), n_tri)
    return rasterize_triangles(tri2d.reshape(-1, 3, 2), image_of, n_views, res, max_block)


def rasterize_triangles(tri: np.ndarray, image_of: np.ndarray, n_images: int, res: int = RESOLUTION,
                        max_block: int = 1 << 22) -> np.ndarray:
    """Rasterise triangles into many binary images at once.

    Parameters
    ----------
    tri : (M, 3, 2) float   corners in pixel coordinates of their image
    image_of : (M,) int     which image each triangle belongs to
    n_images : int
    res : int               image side in pixels
    max_block : int         largest number of (triangle, row, edge) values evaluated at once

    Returns
    -------
    (n_images, res, res) bool
        A pixel is set when its centre lies inside (or on an edge of) a triangle, or when a
        triangle corner falls into it (so sub-pixel and edge-on triangles still leave a mark).

    Examples
    --------
    >>> tri = np.array([[[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]]])
    >>> rasterize_triangles(tri, np.array([0]), 1, res=4)[0].astype(int)
    array([[1, 1, 1, 1],
           [1, 1, 1, 0],
           [1, 1, 0, 0],
           [1, 0, 0, 0]])
    """
    tri = np.asarray(tri, dtype=np.float64)
    image_of = np.asarray(image_of, np.int64)
    image = np.zeros(n_images * res * res, dtype=bool)
    if len(tri) == 0:
        return image.reshape(n_images, res, res)
    # corners: always mark the pixel they fall into
    corner_px = np.clip(np.floor(tri).astype(np.int64), 0, res - 1)
    image[(image_of[:, None] * res + corner_px[..., 1]) * res + corner_px[..., 0]] = True
    # scanline fill: for every row centre a triangle spans, the x-interval it covers (from its
    # three edges) is marked in a per-row difference array; work is O(rows), not O(pixels).
    # The (triangle, row) pairs are enumerated exactly, in blocks, one edge at a time on
    # contiguous arrays: the temporaries stay small and no row is computed twice.
    ymin, ymax = tri[:, :, 1].min(1), tri[:, :, 1].max(1)
    ylo = np.clip(np.ceil(ymin - 0.5), 0, res - 1).astype(np.int64)
    yhi = np.clip(np.floor(ymax - 0.5), 0, res - 1).astype(np.int64)
    height = yhi - ylo + 1
    valid = (height > 0) & (ymax - 0.5 >= 0) & (ymin - 0.5 <= res - 1)
    spanning = np.flatnonzero(valid)
    rows_of = height[spanning]
    rows_before = np.cumsum(rows_of) - rows_of
    start, end = tri[spanning], tri[spanning][:, [1, 2, 0]]         # each edge from its start corner
    edges = [(np.ascontiguousarray(start[:, e, 0]), np.ascontiguousarray(start[:, e, 1]),
              end[:, e, 0] - start[:, e, 0], end[:, e, 1] - start[:, e, 1],
              np.minimum(start[:, e, 1], end[:, e, 1]), np.maximum(start[:, e, 1], end[:, e, 1]))
             for e in range(3)]
    n_lines = n_images * res
    # column-major difference array: the prefix sum runs over res columns of n_lines values
    diff = np.zeros((res, n_lines), np.int32)
    flat = diff.reshape(-1)
    block = max(1, max_block // 8)
    first = 0
    while first < len(spanning):
        last = max(first + 1, int(np.searchsorted(rows_before, rows_before[first] + block, side="left")))
        h = rows_of[first:last]
        n_pairs = int(h.sum())
        rows = np.repeat(ylo[spanning[first:last]] - (rows_before[first:last] - rows_before[first]), h) \
            + np.arange(n_pairs)
        y = rows + 0.5
        xl = np.full(n_pairs, np.inf)
        xr = np.full(n_pairs, -np.inf)
        for px, py, dx, dy, lo, hi in edges:
            py_r, dy_r = np.repeat(py[first:last], h), np.repeat(dy[first:last], h)
            crosses = (np.repeat(lo[first:last], h) <= y) & (y <= np.repeat(hi[first:last], h)) & (dy_r != 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                x = np.repeat(px[first:last], h) + (y - py_r) * np.repeat(dx[first:last], h) / dy_r
            np.minimum(xl, np.where(crosses, x, np.inf), out=xl)
            np.maximum(xr, np.where(crosses, x, -np.inf), out=xr)
        c0 = np.ceil(xl - 0.5)
        c1 = np.floor(xr - 0.5)
        ok = np.isfinite(xl) & (c1 >= 0) & (c0 <= res - 1) & (c0 <= c1)
        line = (np.repeat(image_of[spanning[first:last]], h) * res + rows)[ok]
        c0 = np.clip(c0[ok], 0, res - 1).astype(np.int64)
        c1 = np.clip(c1[ok], 0, res - 1).astype(np.int64) + 1
        # flat indices: numpy's fast path for ufunc.at
        np.add.at(flat, c0 * n_lines + line, np.int32(1))
        inside = c1 < res
        np.add.at(flat, c1[inside] * n_lines + line[inside], np.int32(-1))
        first = last
    for c in range(1, res):
        diff[c] += diff[c - 1]
    image |= (diff > 0).T.reshape(-1)
    return image.reshape(n_images, res, res)


def project_views(points: np.ndarray, res: int = RESOLUTION, margin: float = 1.0) -> np.ndarray:
    """Orthographic projections of points (already in the shape's PCA frame) onto the 10 views.

    Parameters
    ----------
    points : (n, 3) float, metres (any unit: each view is normalised)

    Returns
    -------
    (10, n, 2) float pixel coordinates: each view centred on its projected bounding-box
    centre and scaled so the farthest projected point lies ``margin`` pixels inside the
    inscribed circle (the unit disk of the Zernike basis).
    """
    points = np.asarray(points, float)
    return project_views_many(points, np.array([0, len(points)]), res, margin)


def project_views_many(points: np.ndarray, starts: np.ndarray, res: int = RESOLUTION,
                       margin: float = 1.0) -> np.ndarray:
    """:func:`project_views` of several point sets at once, each normalised on its own.

    Parameters
    ----------
    points : (n, 3) float, the sets one after the other, each in its own PCA frame
    starts : (S + 1,) int, set ``s`` is ``points[starts[s]:starts[s + 1]]`` (none empty)

    Returns
    -------
    (10, n, 2) float pixel coordinates
    """
    bases = _view_bases()                                     # (V, 2, 3)
    starts = np.asarray(starts, np.int64)
    sizes = np.diff(starts)
    uv = np.einsum("vkd,nd->vnk", bases, np.asarray(points, float))
    lo = np.minimum.reduceat(uv, starts[:-1], axis=1)         # (V, S, 2)
    hi = np.maximum.reduceat(uv, starts[:-1], axis=1)
    uv = uv - np.repeat(0.5 * (lo + hi), sizes, axis=1)
    radius = np.maximum.reduceat(np.sqrt((uv ** 2).sum(-1)), starts[:-1], axis=1)[..., None]   # (V, S, 1)
    radius = np.where(radius > 1e-12, radius, 1.0)
    scale = (res / 2.0 - margin) / radius
    out = uv * np.repeat(scale, sizes, axis=1) + res / 2.0
    out[..., 1] = res - out[..., 1]  # y down
    return out


def shape_silhouettes(vertices: np.ndarray, faces: np.ndarray, center: np.ndarray, axes: np.ndarray,
                      res: int = RESOLUTION) -> np.ndarray:
    """(10, res, res) bool silhouettes of a mesh seen in its PCA frame ``R (p - c)``.

    Parameters
    ----------
    vertices : (n, 3) metres; faces : (m, 3) int; center : (3,); axes : (3, 3) rows = principal axes
    """
    local = (np.asarray(vertices, float) - center) @ np.asarray(axes, float).T
    px = project_views(local, res)                       # (V, n, 2)
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        return np.zeros((N_VIEWS, res, res), bool)
    return rasterize_silhouettes(px[:, faces], res)


def zernike_indices(order: int = ZERNIKE_ORDER) -> list[tuple[int, int]]:
    """The (n, m) pairs used: 1 <= n <= order, 0 <= m <= n, n - m even (35 for order 10)."""
    return [(n, m) for n in range(1, order + 1) for m in range(0, n + 1) if (n - m) % 2 == 0]


@lru_cache(maxsize=8)
def zernike_basis(res: int = RESOLUTION, order: int = ZERNIKE_ORDER) -> np.ndarray:
    """(Z, res*res) complex conjugate Zernike polynomials at pixel centres, zero outside the unit disk.

    Includes the ``(n + 1) / pi`` normalisation and the pixel area, so that
    ``silhouette.reshape(-1) @ basis.T`` gives the moments ``Z_nm``.
    """
    c = (np.arange(res) + 0.5) / (res / 2.0) - 1.0
    x, y = np.meshgrid(c, -c, indexing="xy")
    rho = np.sqrt(x * x + y * y)
    theta = np.arctan2(y, x)
    inside = rho <= 1.0
    pixel_area = (2.0 / res) ** 2
    rows = []
    for n, m in zernike_indices(order):
        radial = np.zeros_like(rho)
        for s in range((n - m) // 2 + 1):
            coef = (-1) ** s * factorial(n - s) / (
                factorial(s) * factorial((n + m) // 2 - s) * factorial((n - m) // 2 - s))
            radial += coef * rho ** (n - 2 * s)
        v = radial * np.exp(-1j * m * theta) * inside * (n + 1) / np.pi * pixel_area
        rows.append(v.reshape(-1))
    return np.asarray(rows)


@lru_cache(maxsize=8)
def _zernike_real_basis(res: int) -> np.ndarray:
    """(res * res, 2 Z) real and imaginary parts of :func:`zernike_basis`, side by side: one
    real matrix product gives every moment."""
    basis = zernike_basis(res)
    return np.ascontiguousarray(np.concatenate([basis.real, basis.imag]).T)


def zernike_features(silhouettes: np.ndarray) -> np.ndarray:
    """(V, 35) Zernike magnitudes of (V, res, res) silhouettes, divided by the silhouette area.

    Magnitudes are invariant to in-plane rotation and mirroring; dividing by the area (times
    pi: the area of the unit disk) makes a full disk's moments comparable to a thin shape's.
    """
    res = silhouettes.shape[-1]
    flat = silhouettes.reshape(len(silhouettes), -1)
    basis = _zernike_real_basis(res)
    moments = flat.astype(np.float64) @ basis                           # (V, 2 Z): real | imaginary
    n_moments = basis.shape[1] // 2
    area = np.count_nonzero(flat, axis=1)[:, None] * (2.0 / res) ** 2 / np.pi
    return np.hypot(moments[:, :n_moments], moments[:, n_moments:]) / np.maximum(area, 1e-12)


@lru_cache(maxsize=8)
def _pixel_centres(res: int) -> tuple[np.ndarray, np.ndarray]:
    """(res * res,) x and y of every pixel centre in units of the image half-width, y up."""
    c = (np.arange(res) + 0.5) / (res / 2.0) - 1.0
    return np.tile(c, res), np.repeat(-c, res)


def fourier_features(silhouettes: np.ndarray, n_coeff: int = N_FOURIER, n_bins: int = N_ANGLE_BINS) -> np.ndarray:
    """(V, n_coeff) contour Fourier magnitudes ``|F_k| / |F_0|``, k = 1..n_coeff.

    The contour is described by its centroid-distance signature: the largest distance from
    the silhouette's centroid to a silhouette pixel in each of ``n_bins`` angular bins
    (radius in units of the image half-width). Empty bins stay 0.
    """
    n_views, res, _ = silhouettes.shape
    flat = silhouettes.reshape(n_views, -1)
    v, pixel = np.divmod(np.flatnonzero(flat), res * res)
    signature = np.zeros(n_views * n_bins)
    if len(v):
        px, py = _pixel_centres(res)
        x, y = px[pixel], py[pixel]
        counts = np.maximum(np.count_nonzero(flat, axis=1), 1)
        cx = np.bincount(v, weights=x, minlength=n_views) / counts
        cy = np.bincount(v, weights=y, minlength=n_views) / counts
        x -= cx[v]
        y -= cy[v]
        angle = np.arctan2(y, x)
        angle += np.pi
        angle /= 2 * np.pi
        angle *= n_bins
        key = angle.astype(np.int64)
        key %= n_bins
        key += v * n_bins
        # the farthest pixel of each bin by its squared distance: the square root and the
        # pixel's outer edge are added to the maxima only (both are monotonic, so the same values)
        x *= x
        y *= y
        x += y
        squared = np.full(n_views * n_bins, -1.0)
        np.maximum.at(squared, key, x)                        # flat indices: numpy's fast path
        hit = squared >= 0
        signature[hit] = np.sqrt(squared[hit]) + 0.5 / (res / 2.0)    # a pixel's outer edge
    spectrum = np.abs(np.fft.rfft(signature.reshape(n_views, n_bins), axis=1))
    dc = np.maximum(spectrum[:, :1], 1e-12)
    return spectrum[:, 1:n_coeff + 1] / dc


def light_field(vertices: np.ndarray, faces: np.ndarray, center: np.ndarray, axes: np.ndarray,
                res: int = RESOLUTION) -> np.ndarray:
    """(450,) light-field descriptor: per view 35 Zernike + 10 Fourier magnitudes, views concatenated."""
    sil = shape_silhouettes(vertices, faces, center, axes, res)
    feats = np.concatenate([zernike_features(sil), fourier_features(sil)], axis=1)
    return feats.reshape(-1)


def pca_extents(vertices: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(3,) range of the vertices along the three principal axes (same unit as the vertices)."""
    local = (np.asarray(vertices, float) - center) @ np.asarray(axes, float).T
    if len(local) == 0:
        return np.zeros(3)
    return local.max(0) - local.min(0)


def part_descriptor(vertices, faces, center, axes, object_diagonal: float, res: int = RESOLUTION) -> np.ndarray:
    """(453,) part descriptor: light field + ``EXTENT_WEIGHT`` x PCA extents / object diagonal."""
    diag = object_diagonal if object_diagonal > 0 else 1.0
    ext = pca_extents(vertices, center, axes) / diag
    return np.concatenate([light_field(vertices, faces, center, axes, res), EXTENT_WEIGHT * ext])


def object_descriptor(vertices, faces, center, axes, n_parts: int, res: int = RESOLUTION) -> np.ndarray:
    """(451,) object descriptor: light field of the whole object + ``PART_COUNT_WEIGHT * log2(parts)``.

    The thesis appends the raw part count; on a log scale the count still prefers objects of
    similar complexity, but a 400-part CAD assembly does not swamp every silhouette cue.
    """
    return np.concatenate([light_field(vertices, faces, center, axes, res),
                           [PART_COUNT_WEIGHT * np.log2(max(int(n_parts), 1))]])


PART_DIM = N_VIEWS * (len(zernike_indices()) + N_FOURIER) + 3
OBJECT_DIM = PART_DIM - 3 + 1


def light_fields(meshes, centers: np.ndarray, axes: np.ndarray, res: int = RESOLUTION) -> np.ndarray:
    """(S, 450) light-field descriptors of S meshes at once (one rasterisation, one matrix product).

    Parameters
    ----------
    meshes : sequence of (vertices (n, 3), faces (m, 3)) pairs
    centers : (S, 3) PCA centres; axes : (S, 3, 3) rows = principal axes
    """
    locals_, faces, shapes = [], [], []
    for s_idx, (v, f) in enumerate(meshes):
        f = np.asarray(f, np.int64)
        if len(f) == 0 or len(v) == 0:
            continue
        if f.min() < 0 or f.max() >= len(v):
            # the shapes' vertices are concatenated below: a bad index would read a neighbour's
            raise ValueError(f"shape {s_idx}: face indices {int(f.min())}..{int(f.max())} outside its "
                             f"{len(v)} vertices")
        locals_.append((np.asarray(v, float) - centers[s_idx]) @ np.asarray(axes[s_idx], float).T)
        faces.append(f)
        shapes.append(s_idx)
    n_images = len(meshes) * N_VIEWS
    if shapes:
        starts = np.cumsum([0] + [len(v) for v in locals_])
        px = project_views_many(np.concatenate(locals_), starts, res)                  # (V, n, 2)
        # each shape's triangles view after view, the shapes in order: images in order
        tri = np.concatenate([px[:, f + first].reshape(-1, 3, 2) for f, first in zip(faces, starts)])
        image_of = np.concatenate([np.repeat(s_idx * N_VIEWS + np.arange(N_VIEWS), len(f))
                                   for s_idx, f in zip(shapes, faces)])
    else:
        tri, image_of = np.zeros((0, 3, 2)), np.zeros(0, np.int64)
    n_zernike = len(zernike_indices())
    feats = np.zeros((n_images, n_zernike + N_FOURIER))

    def describe(first: int) -> None:
        # triangles are in image order, so a chunk's triangles are a slice
        last = min(first + IMAGE_CHUNK, n_images)
        lo, hi = np.searchsorted(image_of, [first, last])
        sil = rasterize_triangles(tri[lo:hi], image_of[lo:hi] - first, last - first, res)
        feats[first:last, :n_zernike] = zernike_features(sil)
        feats[first:last, n_zernike:] = fourier_features(sil)

    # chunks of images: the temporaries stay a few MB, and numpy releases the GIL in its
    # loops, so the chunks of one large query run on a thread per core. BLAS runs on one
    # thread meanwhile: its products' last bits depend on how many threads share one, and a
    # descriptor must not depend on the machine (a memex built on a cluster equals one built here)
    firsts = range(0, n_images, IMAGE_CHUNK)
    threads = min(len(firsts), available_cores())
    with single_blas_thread():
        thread_map(describe, firsts, threads)
    return feats.reshape(len(meshes), -1)


def analysis_descriptors(analysis, res: int = RESOLUTION) -> tuple[np.ndarray, np.ndarray]:
    """Part descriptors (P, 453) and the object descriptor (451,) of a ShapeAnalysis.

    Uses the analysis's per-part PCA frames; the object's frame is the PCA frame of all
    its surface samples. Degenerate parts (no faces, zero extent) get a finite descriptor.
    """
    diag = float(analysis.diagonal) if analysis.diagonal > 0 else 1.0
    centers = np.stack([f.center for f in analysis.frames])
    axes = np.stack([f.axes for f in analysis.frames])
    lf = light_fields([(p.vertices, p.faces) for p in analysis.parts], centers, axes, res)
    ext = np.stack([pca_extents(p.vertices, f.center, f.axes) for p, f in zip(analysis.parts, analysis.frames)])
    parts = np.concatenate([lf, EXTENT_WEIGHT * ext / diag], axis=1)
    verts = np.concatenate([p.vertices for p in analysis.parts])
    offs = np.cumsum([0] + [len(p.vertices) for p in analysis.parts])
    faces = np.concatenate([p.faces + offs[i] for i, p in enumerate(analysis.parts)])
    frame = pca_frame(analysis.samples.points)
    obj_lf = light_fields([(verts, faces)], frame.center[None], frame.axes[None], res)[0]
    obj = np.concatenate([obj_lf, [PART_COUNT_WEIGHT * np.log2(max(len(analysis.parts), 1))]])
    return np.nan_to_num(parts, nan=0.0, posinf=0.0, neginf=0.0), np.nan_to_num(obj, nan=0.0, posinf=0.0, neginf=0.0)
