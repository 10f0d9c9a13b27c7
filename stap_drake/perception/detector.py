"""Colour-blob detector: one frame in, object pose and obstacle positions out.

Per frame (the paper's "morphology with OpenCV"): Gaussian pixel noise is
added; the image is segmented by hue in HSV; each class mask is cleaned by a
morphological opening (drops specks) and closing (fills pinholes); the
largest external contour of each class is kept and located by its moments.
A blob that no longer fills its enclosing circle is partly hidden (by the arm,
or the image border): its centre is then the enclosing circle's, which a cut
cannot pull towards the visible side, as long as it stays the expected size.
With depth (spatial) the expected size is known for every blob, so a blob is
taken as whole only if it also fills the expected circle and matches its
radius; else it goes the partly hidden way, and is missed (held, flagged)
unless its enclosing circle has the expected size.
Pixels are back-projected through the pinhole intrinsics and the camera pose:

- planar task (a colour camera looking down): onto a known horizontal plane,
  the object's top face, or the arm's plane (z = 0) for the obstacle centres;
- spatial task (an RGB-D camera): with the depth image. The blob's centroid
  pixel ``(u, v)`` gives the unit ray ``d``; the sphere's centre is on it at
  ``s d``. Each of the blob's own pixels within 0.7 of its radius of the
  centroid is a surface point ``P_i`` (its depth along the optical axis times
  its pixel's ray); the centre is ``r`` from it when ``s = P_i.d + sqrt(r^2 -
  |P_i - (P_i.d) d|^2)``, and ``s`` is the median of these
  (:meth:`Pinhole.sphere_centre`): exact for whichever part of the sphere is
  seen, not only the pixel on the centre's ray (the surface point plus one
  radius along the ray, which that pixel alone would give). A cylinder (axis
  across the view) is treated the same way.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from stap_drake.perception.config import MARKER_RGB, OBJECT_RGB, OBSTACLE_COLOURS
from stap_drake.perception.scene import object_top_z

#: Hue band (degrees either side), and the least saturation and value, of a class.
HUE_BAND_DEG = 10.0
MIN_SATURATION = 0.5
MIN_VALUE = 0.25
#: A blob counts as whole when its area is this share of its enclosing circle's.
WHOLE_FILL = 0.75
#: A partly hidden blob is used only when its enclosing radius is within this
#: share of the expected one.
RADIUS_TOLERANCE = 0.3
#: With depth (spatial) the expected size of every blob is known: a blob is
#: whole only if its area is at least this share of the expected disc's, and
#: any blob is used only if its enclosing radius is within this share of the
#: expected one (a tighter bound than without depth: a sphere more than half
#: hidden has a smaller enclosing circle whose centre is off by up to the
#: shortfall).
WHOLE_FILL_DEPTH = 0.85
DEPTH_RADIUS_TOLERANCE = 0.15
#: Where RenderEngineVtk puts the principal point, relative to CameraInfo's (px).
RENDER_OFFSET_PX = 0.5
#: Plane of the obstacle centres in the planar set-up (the arm's plane), m.
ARM_PLANE_Z_M = 0.0


def camera_pose(position, look_at, up_hint) -> RigidTransform:
    """``X_WC`` of a camera at ``position`` looking at ``look_at``.

    Drake's camera frame: +x right, +y down in the image, +z along the optical
    axis. ``up_hint`` is the world direction that appears upwards.
    """
    p = np.asarray(position, dtype=float)
    z = np.asarray(look_at, dtype=float) - p
    z /= np.linalg.norm(z)
    up = np.asarray(up_hint, dtype=float)
    y = -(up - up.dot(z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), p)


@dataclass
class Pinhole:
    """Intrinsics (pixels, Drake's convention: pixel centres at integers) and pose."""

    fx: float
    fy: float
    cx: float
    cy: float
    X_WC: RigidTransform

    @staticmethod
    def from_camera_info(info, X_WC) -> "Pinhole":
        """The rendered image's pinhole for Drake's ``CameraInfo``.

        RenderEngineVtk draws half a pixel up and left of ``CameraInfo``'s
        principal point (measured: flat discs and spheres at known poses render
        0.5 px up-left of their projection); a real camera's intrinsic
        calibration would absorb this, here it is :data:`RENDER_OFFSET_PX`.
        """
        return Pinhole(
            info.focal_x(),
            info.focal_y(),
            info.center_x() - RENDER_OFFSET_PX,
            info.center_y() - RENDER_OFFSET_PX,
            X_WC,
        )

    def project(self, p_W) -> np.ndarray:
        """Pixel ``(u, v)`` of the world point ``p_W``."""
        p_C = self.X_WC.inverse() @ np.asarray(p_W, dtype=float)
        return np.array([self.fx * p_C[0] / p_C[2] + self.cx, self.fy * p_C[1] / p_C[2] + self.cy])

    def back_project(self, u: float, v: float, plane_z: float) -> np.ndarray | None:
        """World point where the ray of pixel ``(u, v)`` meets the plane ``z = plane_z``.

        Returns None when the ray runs parallel to the plane or away from it.
        """
        d_C = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        R = self.X_WC.rotation().matrix()
        d_W = R @ d_C
        p = self.X_WC.translation()
        if abs(d_W[2]) < 1e-9:
            return None
        s = (plane_z - p[2]) / d_W[2]
        return p + s * d_W if s > 0 else None

    def centre_behind(self, u: float, v: float, depth: float, radius_m: float) -> np.ndarray:
        """World centre of a ``radius_m`` sphere whose surface pixel ``(u, v)`` is at ``depth``.

        ``depth`` is along the optical axis (Drake's depth images); the centre
        is ``radius_m`` beyond the surface point along the pixel's ray.
        """
        d_C = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        p_C = depth * d_C + radius_m * d_C / np.linalg.norm(d_C)
        return self.X_WC @ p_C

    def sphere_centre(self, u, v, us, vs, depths, radius_m: float) -> np.ndarray:
        """World centre of a ``radius_m`` sphere on the ray of pixel ``(u, v)``.

        Each surface pixel ``(us[i], vs[i])`` at ``depths[i]`` (along the optical
        axis) is the point ``P_i``; the centre ``s d`` (``d`` the unit ray of
        ``(u, v)``) is ``radius_m`` from it when ``s = P_i.d + sqrt(r^2 -
        |P_i - (P_i.d) d|^2)`` (the centre behind the visible surface). The
        median over the pixels is exact for any visible part of the sphere,
        not only for the pixel on the centre's ray.
        """
        d = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        d /= np.linalg.norm(d)
        P = (
            np.column_stack(
                [(np.asarray(us) - self.cx) / self.fx, (np.asarray(vs) - self.cy) / self.fy]
                + [np.ones(len(depths))]
            )
            * np.asarray(depths)[:, None]
        )
        along = P @ d
        across_sq = np.maximum(np.sum(P * P, axis=1) - along**2, 0.0)
        s = along + np.sqrt(np.maximum(radius_m**2 - across_sq, 0.0))
        return self.X_WC @ (float(np.median(s)) * d)

    def radius_px(self, p_W, radius_m: float) -> float:
        """Apparent radius (pixels) of a disc of ``radius_m`` at ``p_W``, facing the camera."""
        depth = (self.X_WC.inverse() @ np.asarray(p_W, dtype=float))[2]
        return float(self.fx * radius_m / depth) if depth > 0 else 0.0


def _hue_deg(rgb) -> float:
    hsv = cv2.cvtColor(np.uint8([[np.round(255 * np.asarray(rgb))]]), cv2.COLOR_RGB2HSV)
    return 2.0 * float(hsv[0, 0, 0])


def hue_mask(hsv: np.ndarray, hue_deg: float) -> np.ndarray:
    """Pixels within ``HUE_BAND_DEG`` of ``hue_deg`` (wrapping at 0/360), saturated and lit."""
    lo, hi = (hue_deg - HUE_BAND_DEG) / 2.0, (hue_deg + HUE_BAND_DEG) / 2.0  # OpenCV: 0..180
    s_min, v_min = int(255 * MIN_SATURATION), int(255 * MIN_VALUE)

    def band(a, b):
        return cv2.inRange(hsv, (int(np.ceil(a)), s_min, v_min), (int(np.floor(b)), 255, 255))

    if lo < 0:
        return band(0, hi) | band(180 + lo, 179)
    if hi > 179:
        return band(lo, 179) | band(0, hi - 180)
    return band(lo, hi)


@dataclass
class Blob:
    """A located blob: centre (pixels), area (pixels^2), whether it was whole."""

    u: float
    v: float
    area_px: float
    whole: bool


@dataclass
class Detection:
    """One frame's detections (world, m and rad); None where an item was missed.

    ``target_p`` is the target's ``(x, y)`` (planar) or the object sphere's
    centre ``(x, y, z)`` (spatial: the target point is behind it, see
    :func:`~stap_drake.perception.scene.object_offset`).
    """

    target_p: np.ndarray | None
    target_phi: float | None
    obstacles: list  # of np.ndarray (3,) or None
    #: Per obstacle: located through a partly hidden blob's enclosing circle.
    obstacles_partial: list


class Detector:
    """Finds the object (and its attitude) and each obstacle in an RGB(-D) frame.

    Args:
        camera: the scenario's ``Camera`` parameters.
        pinhole: intrinsics and pose.
        obstacle_radii: radius (m) of each obstacle, in scenario order.
        track_attitude: read the object's attitude from its marker (planar only:
            the spatial camera measures positions, never attitudes).
        spatial: back-project with a depth image (spatial task) instead of
            onto horizontal planes (planar task).
    """

    def __init__(
        self, camera, pinhole: Pinhole, obstacle_radii, *, track_attitude: bool, spatial=False
    ):
        self._cam = camera
        self.pinhole = pinhole
        self.spatial = bool(spatial)
        self.position_size = 3 if spatial else 2
        self._radii = [float(r) for r in obstacle_radii]
        self._track_attitude = track_attitude and not spatial
        k = int(camera.morphology_kernel_px)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        self._object_hue = _hue_deg(OBJECT_RGB)
        self._marker_hue = _hue_deg(MARKER_RGB)
        self._obstacle_hues = [_hue_deg(c) for c in OBSTACLE_COLOURS[: len(self._radii)]]
        self._z_top = object_top_z(camera)

    def noisy(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``rgb`` (uint8) with the camera's Gaussian pixel noise (rounded to levels).

        OpenCV draws the noise (several times faster than numpy's normal on a
        frame), seeded from ``rng`` so a run is reproducible.
        """
        sigma = float(self._cam.pixel_noise_std)
        if sigma == 0:
            return rgb
        noise = np.empty(rgb.shape, dtype=np.int16)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(noise, (0.0,) * 3, (sigma,) * 3)  # one scalar would noise channel 0 only
        return np.clip(rgb.astype(np.int16) + noise, 0, 255).astype(np.uint8)

    def clean(self, mask: np.ndarray) -> np.ndarray:
        """Morphological opening then closing."""
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)

    def _largest(self, mask: np.ndarray):
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        best, best_area = None, 0.0
        for c in contours:
            # Pixel count of the blob (the contour polygon runs through boundary
            # pixel centres, so its own area is smaller by about half a perimeter).
            area = cv2.contourArea(c) + 0.5 * cv2.arcLength(c, True)
            if area >= self._cam.min_blob_area_px and area > best_area:
                best, best_area = c, area
        return best, best_area

    def _locate(self, mask, radius_m: float, point_of) -> tuple[Blob, np.ndarray] | None:
        """The largest blob of ``mask`` and its world point ``point_of(u, v, mask, r_px)``.

        ``point_of`` back-projects a pixel (None when it cannot): onto a plane
        (planar) or with the depth image (spatial).
        """
        c, area = self._largest(mask)
        if c is None:
            return None
        tolerance = DEPTH_RADIUS_TOLERANCE if self.spatial else RADIUS_TOLERANCE
        m = cv2.moments(c)
        if m["m00"] > 0:
            u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
        else:
            u, v = (float(x) for x in c.reshape(-1, 2).mean(axis=0))
        (uc, vc), r_enc = cv2.minEnclosingCircle(c)
        r_enc += 0.5  # to the pixels' outer edge
        if area >= WHOLE_FILL * np.pi * r_enc**2:
            p = point_of(u, v, mask, np.sqrt(area / np.pi))
            if p is None:
                return None
            if not self.spatial:
                return Blob(u, v, area, True), p
            # With depth the blob's expected size is known: a sphere cut along a
            # chord still fills its (smaller) enclosing circle, but not the
            # expected one, and its centroid is pulled to the visible side.
            r_exp = self.pinhole.radius_px(p, radius_m)
            fill = area / (np.pi * r_exp**2) if r_exp > 0 else 0.0
            if abs(r_enc - r_exp) <= tolerance * r_exp and fill >= WHOLE_FILL_DEPTH:
                return Blob(u, v, area, True), p
        # Partly hidden: trust the enclosing circle if it has the expected size.
        p = point_of(uc, vc, mask, r_enc)
        if p is None:
            return None
        r_exp = self.pinhole.radius_px(p, radius_m)
        if abs(r_enc - r_exp) <= tolerance * r_exp:
            return Blob(uc, vc, area, False), p
        return None

    def _on_plane(self, plane_z: float):
        def point_of(u, v, mask, r_px):
            return self.pinhole.back_project(u, v, plane_z)

        return point_of

    def _with_depth(self, depth: np.ndarray, radius_m: float, rng):
        """Back-projection of a blob's pixel with the depth image, to a sphere's centre."""
        sigma = float(self._cam.depth_noise_std_m)

        def point_of(u, v, mask, r_px):
            # The blob's own pixels within 0.7 of its radius of (u, v): off the
            # grazing rim, where the depth changes fastest.
            h, w = mask.shape
            reach = 0.7 * r_px
            half = max(1, int(np.ceil(reach)))
            iu, iv = round(u), round(v)
            u0, u1 = max(0, iu - half), min(w, iu + half + 1)
            v0, v1 = max(0, iv - half), min(h, iv + half + 1)
            if u0 >= u1 or v0 >= v1:
                return None
            vv, uu = np.mgrid[v0:v1, u0:u1]
            z = depth[v0:v1, u0:u1]
            keep = (mask[v0:v1, u0:u1] > 0) & np.isfinite(z) & (z > 0)
            keep &= (uu - u) ** 2 + (vv - v) ** 2 <= max(reach, 1.0) ** 2
            if not keep.any():
                return None
            z = z[keep].astype(float)
            if sigma > 0 and rng is not None:
                z = z + rng.normal(0.0, sigma, z.size)
            return self.pinhole.sphere_centre(u, v, uu[keep], vv[keep], z, radius_m)

        return point_of

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None, rng=None) -> Detection:
        """Detections in one (already noisy) frame.

        Args:
            rgb: colour image (H, W, 3), uint8.
            depth: spatial: depth image (H, W), m along the optical axis.
            rng: spatial: draws the depth noise (None: no noise).
        """
        if self.spatial:
            if depth is None:
                raise ValueError("Detector: the spatial detector needs a depth image")
            return self._detect_spatial(
                rgb, np.asarray(depth, dtype=float).reshape(rgb.shape[:2]), rng
            )
        return self._detect_planar(rgb)

    def _detect_spatial(self, rgb, depth, rng) -> Detection:
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        r = float(self._cam.object_radius_m)
        found = self._locate(
            self.clean(hue_mask(hsv, self._object_hue)), r, self._with_depth(depth, r, rng)
        )
        blobs = [
            self._locate(self.clean(hue_mask(hsv, hue)), ro, self._with_depth(depth, ro, rng))
            for hue, ro in zip(self._obstacle_hues, self._radii, strict=True)
        ]
        return Detection(None if found is None else found[1], None, *_obstacles(blobs))

    def _detect_planar(self, rgb) -> Detection:
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        marker = hue_mask(hsv, self._marker_hue)
        # The marker lies on the object: together they are the whole disc.
        obj_mask = self.clean(hue_mask(hsv, self._object_hue) | marker)
        found = self._locate(obj_mask, self._cam.object_radius_m, self._on_plane(self._z_top))
        target_xy, phi = None, None
        if found is not None:
            blob, p = found
            target_xy = p[:2]
            if self._track_attitude:
                phi = self._attitude(marker, blob, p)
        blobs = [
            self._locate(self.clean(hue_mask(hsv, hue)), r, self._on_plane(ARM_PLANE_Z_M))
            for hue, r in zip(self._obstacle_hues, self._radii, strict=True)
        ]
        return Detection(target_xy, phi, *_obstacles(blobs))

    def partial_error_bound(self, radius_m: float) -> float:
        """How far a partly hidden blob's centre can be from the item's (m).

        Less than half of a disc of radius ``r`` is seen when the arm cuts it along a
        chord of half-length ``c``: the enclosing circle is then the chord's, ``c``
        in radius, centred ``sqrt(r^2 - c^2)`` from the disc's centre. A partial blob
        is used only while ``c >= (1 - tolerance) r``, so the centre is off by at
        most ``sqrt(1 - (1 - tolerance)^2) r``: 0.53 r with depth (measured on
        iiwa_moving_vision: 16 mm for a 40 mm sphere, against 21 mm), 0.71 r without.
        """
        tol = DEPTH_RADIUS_TOLERANCE if self.spatial else RADIUS_TOLERANCE
        return float(np.sqrt(1.0 - (1.0 - tol) ** 2) * radius_m)

    def _attitude(self, marker_mask, blob: Blob, p_object) -> float | None:
        """Object attitude: direction from the disc's centre to its marker bar's centroid.

        The bar is only a few pixels wide, so it is not opened (that would erase
        it); specks are excluded by keeping only marker pixels on the disc.
        """
        r_px = self.pinhole.radius_px(p_object, self._cam.object_radius_m)
        disc = np.zeros_like(marker_mask)
        cv2.circle(disc, (round(blob.u), round(blob.v)), max(1, round(r_px)), 255, -1)
        m = cv2.moments(marker_mask & disc, binaryImage=True)
        if m["m00"] < self._cam.min_blob_area_px:
            return None
        p = self.pinhole.back_project(m["m10"] / m["m00"], m["m01"] / m["m00"], self._z_top)
        if p is None:
            return None
        d = p[:2] - p_object[:2]
        if np.linalg.norm(d) < 0.1 * self._cam.object_radius_m:
            return None  # the bar is hidden: its centroid says nothing
        return float(np.arctan2(d[1], d[0]))


def _obstacles(blobs) -> tuple[list, list]:
    """``(positions, partial flags)`` of located obstacle blobs (None: missed)."""
    return (
        [None if b is None else b[1] for b in blobs],
        [b is not None and not b[0].whole for b in blobs],
    )
