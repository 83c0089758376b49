"""Ray-cast renderer on Open3D's ``RaycastingScene`` (CPU, Embree).

A :class:`Scene` is a triangle soup with per-triangle attributes: class id, instance id,
strip index (which crop row or lane the triangle belongs to), material, and albedo in RGB
and a NIR band. :class:`Renderer` casts one ray per pixel and returns per-pixel RGB, NIR,
metric depth (z in the optical frame), class, instance, strip and material; sun shadows come
from a shadow map cast once per scene and sun (:mod:`agrivision.sim.shadow_map`) or, with
``Lighting.shadow_texel_m = 0``, from a second ray per pixel towards the sun. A stereo pair is
the same renderer with two cameras.

Shading is Lambertian with a sky / ambient term: ``L = albedo * (ambient + sun * max(0, n.s)
* lit + flash * |n.d| / r^2)``, then exposure, display gamma, optional blur and sensor noise.
The flash term is a point light at the camera's optical centre (``d`` the unit view ray, ``r``
the distance in m; Baweja et al. 2017 imaged stalks under high-power flashes); it is 0 unless
:attr:`Lighting.flash` is set. Ground truth (depth, classes, instances) never sees the sensor
effects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from agrivision.classes import BACKGROUND as CLASS_BACKGROUND
from agrivision.errors import ConfigError, GeometryError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3
from agrivision.sim.shadow_map import ShadowMap

FloatArray = NDArray[np.float64]

#: Materials: what a surface is, independent of its crop-row class (seed 4 needs plant vs soil).
MATERIALS = {"soil": 0, "plant": 1, "weed": 2, "dead": 3, "straw": 4, "offshoot": 5}

#: Strip index of triangles outside every crop row and lane.
NO_STRIP = -1
#: Offset (m) of shadow-ray origins along the surface normal, against self-intersection.
SHADOW_EPSILON_M = 1e-3
#: Display gamma applied after linear shading (images look like a camera's, not linear).
DISPLAY_GAMMA = 2.2
#: Sensor noise comes from a bank of normal draws (:meth:`Renderer._noise`) of at least this
#: many values, drawn from this seed.
NOISE_BANK_MIN = 1 << 22
NOISE_BANK_SEED = 20261217


@dataclass
class Scene:
    """A triangle soup with per-triangle attributes.

    Attributes:
        vertices: ``(V, 3)`` float32 field-frame coordinates (m).
        triangles: ``(T, 3)`` int32 vertex indices.
        class_id: ``(T,)`` uint8 crop-row class (0 background, 1 crop, 2 lane).
        instance_id: ``(T,)`` int32 plant / weed instance (0 = none).
        strip: ``(T,)`` int16 strip index: ``2 i`` for crop row i, ``2 i + 1`` for the lane
            between rows i and i + 1, -1 elsewhere.
        material: ``(T,)`` uint8 material code (:data:`MATERIALS`).
        albedo_rgb: ``(T, 3)`` float32 linear reflectance in [0, 1].
        albedo_nir: ``(T,)`` float32 NIR reflectance in [0, 1].
    """

    vertices: NDArray[np.float32]
    triangles: NDArray[np.int32]
    class_id: NDArray[np.uint8]
    instance_id: NDArray[np.int32]
    strip: NDArray[np.int16]
    material: NDArray[np.uint8]
    albedo_rgb: NDArray[np.float32]
    albedo_nir: NDArray[np.float32]

    def __post_init__(self) -> None:
        t = len(self.triangles)
        for name in ("class_id", "instance_id", "strip", "material", "albedo_nir"):
            if len(getattr(self, name)) != t:
                raise GeometryError(f"scene {name}: expected {t} values, got {len(getattr(self, name))}")
        if self.albedo_rgb.shape != (t, 3):
            raise GeometryError(f"scene albedo_rgb: expected ({t}, 3), got {self.albedo_rgb.shape}")

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @classmethod
    def concat(cls, parts: list[Scene]) -> Scene:
        """One scene from several (vertex indices are shifted)."""
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return cls(
            vertices=np.concatenate([p.vertices for p in parts]).astype(np.float32),
            triangles=np.concatenate([p.triangles + o for p, o in zip(parts, offsets, strict=True)]
                                     ).astype(np.int32),
            class_id=np.concatenate([p.class_id for p in parts]).astype(np.uint8),
            instance_id=np.concatenate([p.instance_id for p in parts]).astype(np.int32),
            strip=np.concatenate([p.strip for p in parts]).astype(np.int16),
            material=np.concatenate([p.material for p in parts]).astype(np.uint8),
            albedo_rgb=np.concatenate([p.albedo_rgb for p in parts]).astype(np.float32),
            albedo_nir=np.concatenate([p.albedo_nir for p in parts]).astype(np.float32),
        )


@dataclass(frozen=True)
class Lighting:
    """Sun, sky and an optional camera flash.

    Attributes:
        sun_azimuth_deg: sun direction, degrees CCW from the field x axis.
        sun_elevation_deg: sun height above the horizon (degrees, > 0).
        sun: direct-light irradiance (relative units).
        ambient: sky / ambient irradiance (relative units).
        sky_rgb, sky_nir: linear radiance of pixels that see the sky.
        shadows: the sun casts shadows.
        shadow_texel_m: texel (m) of the shadow map that decides them
            (:mod:`agrivision.sim.shadow_map`: built once per scene and sun, then one lookup
            per pixel; edges placed within a texel); 0 casts an exact shadow ray per pixel.
        shadow_range_m: with shadow rays, occluders farther than this along the sun ray are
            ignored. Field objects are under 1 m tall, so 3 m covers shadows down to ~20 deg
            sun elevation and lets Embree stop traversal early (about halves the ray cost).
        flash: irradiance (relative units, like ``sun``) of a point light at the rendering
            camera's optical centre on a surface facing it 1 m away; a surface at ``r`` metres
            whose normal makes angle ``i`` with the view ray receives ``flash * cos(i) / r^2``.
            It casts no shadow rays: a light at the eye hides every shadow behind the object
            that casts it. A stereo pair gets one flash per camera. 0 (the default) leaves
            every rendering exactly as without it; ``sun = 0`` gives a flash-only scene.
    """

    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 35.0
    sun: float = 0.85
    ambient: float = 0.30
    sky_rgb: tuple[float, float, float] = (0.55, 0.65, 0.85)
    sky_nir: float = 0.4
    shadows: bool = True
    shadow_range_m: float = 3.0
    shadow_texel_m: float = 0.01
    flash: float = 0.0

    def __post_init__(self) -> None:
        if not self.shadow_range_m > 0:
            raise ConfigError(f"shadow_range_m: expected > 0 m, got {self.shadow_range_m}")
        if not 0 < self.sun_elevation_deg <= 90:
            raise ConfigError(f"sun_elevation_deg: expected (0, 90], got {self.sun_elevation_deg}")
        if self.sun < 0 or self.ambient < 0:
            raise ConfigError("lighting: expected sun and ambient >= 0")
        if not self.shadow_texel_m >= 0:
            raise ConfigError("shadow_texel_m: expected >= 0 m (0 = a shadow ray per pixel), "
                              f"got {self.shadow_texel_m}")
        if not self.flash >= 0:
            raise ConfigError(f"lighting flash: expected >= 0, got {self.flash}")

    @property
    def sun_direction(self) -> FloatArray:
        """Unit vector from the scene towards the sun (field frame)."""
        az, el = np.radians(self.sun_azimuth_deg), np.radians(self.sun_elevation_deg)
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


@dataclass(frozen=True)
class SensorModel:
    """Camera effects applied to RGB and NIR (never to ground truth).

    Attributes:
        exposure: gain on the linear radiance.
        noise_sigma: Gaussian noise, in 8-bit grey levels.
        blur_sigma_px: Gaussian blur (0 = none), e.g. for motion or defocus.
        white_balance: linear gains on red, green and blue (a camera's white balance that is
            off); NIR is left alone.
        vignetting: share of the brightness lost in the image corners (``1 - v r^2`` with r
            the distance from the centre over the half diagonal; 0 = none).
        jpeg_quality: the RGB image is JPEG-encoded and decoded at this quality (1-100; 0 =
            none), as a compressed image topic delivers it.
    """

    exposure: float = 1.0
    noise_sigma: float = 2.0
    blur_sigma_px: float = 0.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.0
    jpeg_quality: int = 0

    def __post_init__(self) -> None:
        if not self.exposure > 0 or self.noise_sigma < 0 or self.blur_sigma_px < 0:
            raise ConfigError("sensor: expected exposure > 0, noise_sigma >= 0, blur_sigma_px >= 0")
        if len(self.white_balance) != 3 or not all(g > 0 for g in self.white_balance):
            raise ConfigError(f"sensor white_balance: expected three gains > 0, got {self.white_balance}")
        if not 0 <= self.vignetting < 1:
            raise ConfigError(f"sensor vignetting: expected a share in [0, 1), got {self.vignetting}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"sensor jpeg_quality: expected 0 (none) or 1-100, got {self.jpeg_quality}")


@dataclass
class Rendering:
    """One rendered view.

    Attributes:
        rgb: ``(H, W, 3)`` uint8.
        nir: ``(H, W)`` uint8.
        depth: ``(H, W)`` float32 z in the optical frame (m); 0 = no return (sky).
        class_id: ``(H, W)`` uint8; sky is 0.
        instance_id: ``(H, W)`` int32; 0 = none.
        strip: ``(H, W)`` int16 strip index (-1 = none).
        material: ``(H, W)`` uint8 material code; sky is 255.
        lit: ``(H, W)`` bool, True where the sun reaches the surface (False in shadow or sky).
    """

    rgb: NDArray[np.uint8]
    nir: NDArray[np.uint8]
    depth: NDArray[np.float32]
    class_id: NDArray[np.uint8]
    instance_id: NDArray[np.int32]
    strip: NDArray[np.int16]
    material: NDArray[np.uint8]
    lit: NDArray[np.bool_]
    extra: dict[str, object] = field(default_factory=dict)


#: Material code of pixels that see the sky.
SKY_MATERIAL = 255


class Renderer:
    """Casts camera rays into a :class:`Scene`.

    Args:
        scene: the triangles to render (the acceleration structure is built once).
        threads: ray-casting threads (0 = all cores).
    """

    def __init__(self, scene: Scene, threads: int = 0) -> None:
        self.scene = scene
        self.threads = threads
        self._raycaster = o3d.t.geometry.RaycastingScene(nthreads=threads)
        self._raycaster.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(scene.vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(scene.triangles, dtype=np.uint32)),
        )
        self._ray_cache: dict[PinholeCamera, NDArray[np.float32]] = {}
        self._shadow_maps: dict[tuple[object, ...], ShadowMap] = {}
        self._noise_bank = np.empty(0, np.float32)
        # Per-triangle tables with one more row for rays that miss (the sky), so a rendering
        # is one gather per output instead of a gather and a select.
        self._albedo = np.vstack([np.column_stack([scene.albedo_rgb, scene.albedo_nir]),
                                  np.zeros((1, 4))]).astype(np.float32)
        self._class_id = np.append(scene.class_id, CLASS_BACKGROUND).astype(np.uint8)
        self._instance_id = np.append(scene.instance_id, 0).astype(np.int32)
        self._strip = np.append(scene.strip, NO_STRIP).astype(np.int16)
        self._material = np.append(scene.material, SKY_MATERIAL).astype(np.uint8)

    def _optical_rays(self, camera: PinholeCamera) -> NDArray[np.float32]:
        """``(H*W, 3)`` unit pixel rays in the optical frame, cached per camera."""
        rays = self._ray_cache.get(camera)
        if rays is None:
            rays = camera.pixel_rays(camera.pixel_grid()).reshape(-1, 3).astype(np.float32)
            self._ray_cache[camera] = rays
        return rays

    def cast(self, origins: NDArray[np.float32], directions: NDArray[np.float32]
             ) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        """Raw ray cast: ``(N,)`` distances (inf = miss), triangle ids (-1 = miss), normals ``(N, 3)``."""
        rays = np.empty((len(directions), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        out = self._raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        t_hit = out["t_hit"].numpy()
        prim = out["primitive_ids"].numpy().astype(np.int64)
        prim[~np.isfinite(t_hit)] = -1
        return t_hit, prim, out["primitive_normals"].numpy()

    def _cast_view(self, d_opt: NDArray[np.float32], world_from_optical: SE3
                   ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32],
                              NDArray[np.intp], NDArray[np.float32]]:
        """One camera's primary rays: origin ``(3,)``, world directions ``(N, 3)``, distances,
        table rows (the triangle id; misses get the tables' last row, the sky) and normals."""
        rays = np.empty((len(d_opt), 6), np.float32)
        origin = world_from_optical.translation.astype(np.float32)
        rays[:, :3] = origin
        d_world = np.dot(d_opt, world_from_optical.rotation.T.astype(np.float32))
        rays[:, 3:] = d_world
        out = self._raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        # Open3D marks a miss with INVALID_ID (2^32 - 1): clipping it to the triangle count
        # points it at the sky row without a select.
        idx = np.minimum(out["primitive_ids"].numpy(), np.uint32(self.scene.n_triangles)).astype(np.intp)
        return origin, d_world, out["t_hit"].numpy(), idx, out["primitive_normals"].numpy()

    def render(
        self,
        camera: PinholeCamera,
        world_from_optical: SE3,
        lighting: Lighting = Lighting(),
        sensor: SensorModel | None = SensorModel(),
        rng: np.random.Generator | None = None,
        texture: SurfaceShader | None = None,
    ) -> Rendering:
        """Render one view.

        Args:
            camera: intrinsics (distortion is honoured: rays go through the distorted pixels).
            world_from_optical: pose of the optical frame in the field frame.
            lighting: sun and sky.
            sensor: camera effects (None = ideal, noise-free images).
            rng: noise generator (required when ``sensor.noise_sigma > 0``).
            texture: per-pixel albedo shader at the hit points
                (:class:`agrivision.sim.appearance.SurfaceTexture`); None = the scene's albedo.
        """
        h, w = camera.height, camera.width
        d_opt = self._optical_rays(camera)
        origin, d_world, t_hit, idx, normals = self._cast_view(d_opt, world_from_optical)
        hit = idx < self.scene.n_triangles

        depth = np.where(hit, t_hit * d_opt[:, 2], np.float32(0.0))
        # Two-sided surfaces: turn each normal towards the camera.
        flip = np.where(np.einsum("ij,ij->i", normals, d_world) > 0, np.float32(-1.0), np.float32(1.0))
        sun_dir = lighting.sun_direction.astype(np.float32)
        cos_sun = np.maximum(np.dot(normals, sun_dir) * flip, np.float32(0.0)) * hit
        lit = cos_sun > 0
        if lighting.shadows and np.any(lit):
            if lighting.shadow_texel_m > 0:
                shadow_map = self._shadow_map(sun_dir, lighting.shadow_texel_m)
                distance = np.where(hit, t_hit, np.float32(0.0))
                lit &= shadow_map.lit_along_rays(origin, d_world, distance, normals)
            else:
                sel = np.flatnonzero(lit)
                rays = np.empty((sel.size, 6), np.float32)
                rays[:, :3] = (origin + d_world[sel] * t_hit[sel, None]
                               + SHADOW_EPSILON_M * flip[sel, None] * normals[sel])
                rays[:, 3:] = sun_dir
                occluded = self._raycaster.test_occlusions(
                    o3d.core.Tensor.from_numpy(rays), tfar=lighting.shadow_range_m, nthreads=self.threads
                ).numpy()
                lit[sel[occluded]] = False
            cos_sun *= lit
        irradiance = np.float32(lighting.ambient) + np.float32(lighting.sun) * cos_sun
        if lighting.flash > 0:
            irradiance += self._flash(lighting.flash, normals, d_world, t_hit, hit)
        # RGB and NIR shaded, exposed and noised together as one 4-channel image.
        albedo = np.take(self._albedo, idx, axis=0)
        if texture is not None:
            points = origin + d_world * np.where(hit, t_hit, np.float32(0.0))[:, None]
            albedo = texture.shade(albedo, points, np.take(self._material, idx))
        radiance = albedo * irradiance[:, None]
        radiance[~hit] = (*lighting.sky_rgb, lighting.sky_nir)
        image = self._expose(radiance.reshape(h, w, 4), sensor, rng)
        return Rendering(
            rgb=cv2.cvtColor(image, cv2.COLOR_RGBA2RGB), nir=cv2.extractChannel(image, 3),
            depth=depth.reshape(h, w),
            class_id=np.take(self._class_id, idx).reshape(h, w),
            instance_id=np.take(self._instance_id, idx).reshape(h, w),
            strip=np.take(self._strip, idx).reshape(h, w),
            material=np.take(self._material, idx).reshape(h, w),
            lit=lit.reshape(h, w),
        )

    def _shadow_map(self, sun_direction: NDArray[np.float32], texel_m: float) -> ShadowMap:
        """The scene's shadow map for this sun, built on first use."""
        key = (tuple(np.round(sun_direction, 9)), texel_m)
        shadow_map = self._shadow_maps.get(key)
        if shadow_map is None:
            shadow_map = ShadowMap(self.cast, self.scene.vertices, self.scene.triangles, sun_direction, texel_m)
            self._shadow_maps[key] = shadow_map
        return shadow_map

    def render_labels(self, camera: PinholeCamera, world_from_optical: SE3
                      ) -> tuple[NDArray[np.uint8], NDArray[np.int16]]:
        """Class and strip masks only (one ray cast, no shading): ``(H, W)`` uint8, int16."""
        h, w = camera.height, camera.width
        *_, idx, _ = self._cast_view(self._optical_rays(camera), world_from_optical)
        return np.take(self._class_id, idx).reshape(h, w), np.take(self._strip, idx).reshape(h, w)

    def render_stereo(
        self,
        camera: PinholeCamera,
        world_from_left: SE3,
        baseline_m: float,
        lighting: Lighting = Lighting(),
        sensor: SensorModel | None = SensorModel(),
        rng: np.random.Generator | None = None,
        texture: SurfaceShader | None = None,
    ) -> tuple[Rendering, Rendering]:
        """A rectified stereo pair: the right camera sits ``baseline_m`` along the left's +x."""
        if not baseline_m > 0:
            raise ConfigError(f"baseline_m: expected > 0 m, got {baseline_m}")
        right = world_from_left @ SE3(np.eye(3), np.array([baseline_m, 0.0, 0.0]))
        return (self.render(camera, world_from_left, lighting, sensor, rng, texture),
                self.render(camera, right, lighting, sensor, rng, texture))

    @staticmethod
    def _flash(flash: float, normals: NDArray[np.float32], d_world: NDArray[np.float32],
               t_hit: NDArray[np.float32], hit: NDArray[np.bool_]) -> NDArray[np.float32]:
        """``(N,)`` irradiance of a point light at the ray origin: ``flash * |n.d| / r^2``
        (two-sided surfaces; ``d`` unit rays, so ``r`` is the hit distance in m; 0 on a miss)."""
        r = np.where(hit, t_hit, np.float32(1.0))
        cos_in = np.abs(np.einsum("ij,ij->i", normals, d_world))
        return np.where(hit, np.float32(flash) * cos_in / (r * r), np.float32(0.0)).astype(np.float32)

    def _expose(self, linear: NDArray[np.float32], sensor: SensorModel | None,
                rng: np.random.Generator | None) -> NDArray[np.uint8]:
        """Linear radiance ``(H, W, C)`` -> 8-bit image: white balance, vignetting, exposure,
        display gamma, blur, noise, JPEG (each skipped at its identity value)."""
        if sensor is not None and sensor.white_balance != (1.0, 1.0, 1.0):
            linear = linear * np.asarray([*sensor.white_balance, 1.0][: linear.shape[-1]], np.float32)
        if sensor is not None and sensor.vignetting > 0:
            linear = linear * _vignette(linear.shape[0], linear.shape[1], sensor.vignetting)[..., None]
        image = self._expose_gamma_noise(linear, sensor, rng)
        if sensor is not None and sensor.jpeg_quality > 0:
            image = _jpeg_round_trip(image, sensor.jpeg_quality)
        return image

    def _expose_gamma_noise(self, linear: NDArray[np.float32], sensor: SensorModel | None,
                            rng: np.random.Generator | None) -> NDArray[np.uint8]:
        gain = 1.0 if sensor is None else sensor.exposure
        # Radiance is never negative; above 1 it saturates in the final conversion.
        img = cv2.pow(linear, 1.0 / DISPLAY_GAMMA)
        if sensor is not None and sensor.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), sensor.blur_sigma_px)
        scale = 255.0 * gain ** (1.0 / DISPLAY_GAMMA)
        if sensor is None or sensor.noise_sigma == 0:
            return cv2.convertScaleAbs(img, alpha=scale)
        if rng is None:
            raise ConfigError("render: a random generator is needed for sensor noise")
        # One pass: round(scale * img + sigma * noise) saturated to [0, 255].
        noise = self._noise(img.shape, rng)
        return cv2.addWeighted(img, scale, noise, float(sensor.noise_sigma), 0.0, dtype=cv2.CV_8U)

    def _noise(self, shape: tuple[int, ...], rng: np.random.Generator) -> NDArray[np.float32]:
        """Standard normal noise of ``shape``: a window of the renderer's noise bank at an
        offset drawn from ``rng``.

        A fresh ``standard_normal`` per frame cost more than all the shading (6-18 ms for
        640x480x4). Within a frame the window's values are independent normal draws; frames
        share the bank at different offsets, so the same ``rng`` seed gives the same images
        and another seed other noise. The bank holds at least 4 frames, drawn once from a
        fixed seed.
        """
        n = int(np.prod(shape))
        if self._noise_bank.size < 4 * n:
            bank_rng = np.random.default_rng(NOISE_BANK_SEED)
            self._noise_bank = bank_rng.standard_normal(max(4 * n, NOISE_BANK_MIN), np.float32)
        start = int(rng.integers(0, self._noise_bank.size - n + 1))
        return self._noise_bank[start: start + n].reshape(shape)


def _vignette(height: int, width: int, strength: float) -> NDArray[np.float32]:
    """``(H, W)`` gain ``1 - strength * r^2``, r the distance from the image centre over the
    half diagonal."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((u - (width - 1) / 2) ** 2 + (v - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2
                                                                      + ((height - 1) / 2) ** 2)
    return (1.0 - np.float32(strength) * r2).astype(np.float32)


def _jpeg_round_trip(image: NDArray[np.uint8], quality: int) -> NDArray[np.uint8]:
    """The RGB channels of an ``(H, W, 3 | 4)`` image JPEG-encoded and decoded (NIR untouched)."""
    bgr = np.ascontiguousarray(image[..., 2::-1])
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ConfigError(f"sensor jpeg_quality {quality}: OpenCV could not encode the image")
    out = image.copy()
    out[..., :3] = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1]
    return out


class SurfaceShader(Protocol):
    """What :meth:`Renderer.render` needs of a texture (:class:`agrivision.sim.appearance.SurfaceTexture`)."""

    def shade(self, albedo: NDArray[np.float32], points: NDArray[np.float32],
              material: NDArray[np.uint8]) -> NDArray[np.float32]: ...
