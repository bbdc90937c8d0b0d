"""The ball's colour: a Gaussian in normalized rg chromaticity, learned from marked images.

Chromaticity r = R / (R + G + B), g = G / (R + G + B) does not change when the light gets
brighter or dimmer, so one model holds from the ball's lit side to its shaded side and across
lighting changes. A pixel belongs to the ball when its Mahalanobis distance d to the model is
below ``max_mahalanobis`` and it is bright enough for its chroma to mean something
(``min_intensity_dn``, the mean of B, G, R). For speed the model is baked into a 3-D lookup table
over quantized BGR (:attr:`ColourModel.lut`, 256 kB of uint8, cache-resident), applied by a
compiled loop to a BGR image or straight to the 2 x 2 cells of a raw Bayer mosaic (no
demosaicing).

Files: ``balls/<ball>.colour.yaml``, written by :func:`save_colour_model`, read (strictly) by
:func:`load_colour_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from ballbal._numba import numba
import numpy as np
import yaml

from ballbal.errors import ConfigError
from ballbal.yaml_files import read_yaml

FORMAT = "ballbal-colour-model"
VERSION = 1
#: Quantization of the lookup table: bins per channel, and the bit shift from 8-bit values.
LUT_BINS = 64
_LUT_SHIFT = 2


def chroma_rg(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chromaticity (..., 2) and mean intensity (...) in DN of BGR colours (..., 3)."""
    bgr = np.asarray(bgr, dtype=np.float64)
    total = bgr.sum(axis=-1)
    safe = np.maximum(total, 1e-9)[..., None]
    return np.stack([bgr[..., 2], bgr[..., 1]], axis=-1) / safe, total / 3.0


@dataclass(frozen=True)
class ColourModel:
    """Gaussian ball colour in rg chromaticity.

    Attributes
    ----------
    mean_rg : (2,) mean chromaticity.
    cov_rg : (2, 2) covariance, symmetric positive definite.
    max_mahalanobis : distance d below which a pixel is ball.
    min_intensity_dn : pixels darker than this (mean of B, G, R, 0..255) are never ball.
    """

    mean_rg: np.ndarray
    cov_rg: np.ndarray
    max_mahalanobis: float
    min_intensity_dn: float

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean_rg, dtype=float).reshape(-1)
        cov = np.asarray(self.cov_rg, dtype=float)
        if mean.shape != (2,) or cov.shape != (2, 2):
            raise ValueError("mean_rg must be (2,) and cov_rg (2, 2)")
        if not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() <= 0:
            raise ValueError("cov_rg must be symmetric positive definite")
        if self.max_mahalanobis <= 0 or not 0 <= self.min_intensity_dn < 255:
            raise ValueError("max_mahalanobis must be > 0 and min_intensity_dn in [0, 255)")
        object.__setattr__(self, "mean_rg", mean)
        object.__setattr__(self, "cov_rg", cov)

    def albedo_bgr(self, peak: float = 0.78) -> tuple[float, float, float]:
        """A BGR reflectance (in [0, 1], largest channel ``peak``) of the model's mean
        chromaticity: the ball's colour for rendering it (the virtual cameras)."""
        r, g = self.mean_rg
        bgr = np.clip(np.array([1.0 - r - g, g, r]), 0.0, None)
        return tuple(float(v) for v in peak * bgr / bgr.max())

    def mahalanobis(self, bgr: np.ndarray) -> np.ndarray:
        """Distance d (...) of BGR colours (..., 3) to the model; inf for too dark pixels."""
        rg, intensity = chroma_rg(bgr)
        diff = rg - self.mean_rg
        d2 = np.einsum("...i,ij,...j->...", diff, np.linalg.inv(self.cov_rg), diff)
        return np.where(intensity >= self.min_intensity_dn, np.sqrt(d2), np.inf)

    def membership(self, bgr: np.ndarray) -> np.ndarray:
        """Soft ball membership (...) in [0, 1] of BGR colours (..., 3); 0.5 at the threshold."""
        d = self.mahalanobis(bgr)
        z = np.clip((d - self.max_mahalanobis) / (0.25 * self.max_mahalanobis), -50, 50)
        return 1.0 / (1.0 + np.exp(z))

    @cached_property
    def lut(self) -> np.ndarray:
        """(LUT_BINS,) * 3 uint8 membership * 255 at the bin centres, indexed [b, g, r]."""
        centres = (np.arange(LUT_BINS) + 0.5) * (256.0 / LUT_BINS)
        b, g, r = np.meshgrid(centres, centres, centres, indexing="ij")
        return np.rint(255.0 * self.membership(np.stack([b, g, r], axis=-1))).astype(np.uint8)

    def probability_map(self, bgr_image: np.ndarray) -> np.ndarray:
        """Ball membership (h, w) uint8, 0..255, of a BGR image (h, w, 3) uint8."""
        out = np.empty(bgr_image.shape[:2], np.uint8)
        _lut_bgr_kernel(bgr_image, self.lut, out)
        return out

    def probability_map_bayer(self, raw: np.ndarray) -> np.ndarray:
        """Ball membership (h / 2, w / 2) uint8 of the 2 x 2 cells of an RGGB mosaic (h, w).

        Each cell is one colour (R, the mean of the two Gs, B), centred at full-resolution
        coordinate 2 i + 0.5; odd trailing rows or columns are ignored.
        """
        out = np.empty((raw.shape[0] // 2, raw.shape[1] // 2), np.uint8)
        _lut_bayer_kernel(raw, self.lut, out)
        return out


@numba.njit(cache=True, nogil=True)
def _lut_bgr_kernel(bgr, table, out):
    """out[i, j] = table[b >> s, g >> s, r >> s] for BGR pixels (h, w, 3) uint8."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = table[bgr[i, j, 0] >> _LUT_SHIFT, bgr[i, j, 1] >> _LUT_SHIFT,
                              bgr[i, j, 2] >> _LUT_SHIFT]


@numba.njit(cache=True, nogil=True)
def _lut_bayer_kernel(raw, table, out):
    """out[i, j] = the table at the colour of RGGB cell (i, j) of ``raw`` (h, w) uint8."""
    for i in range(out.shape[0]):
        top, bottom = raw[2 * i], raw[2 * i + 1]
        for j in range(out.shape[1]):
            green2 = np.int32(top[2 * j + 1]) + np.int32(bottom[2 * j])
            out[i, j] = table[bottom[2 * j + 1] >> _LUT_SHIFT, green2 >> (_LUT_SHIFT + 1),
                              top[2 * j] >> _LUT_SHIFT]


@dataclass(frozen=True)
class SeparationReport:
    """How well a model separates ball and background pixels of marked images.

    Attributes
    ----------
    auc : area under the ROC curve of -d (1 perfect, 0.5 chance).
    true_positive_rate : ball pixels accepted at the model's threshold.
    false_positive_rate : background pixels accepted at the threshold.
    n_ball, n_background : pixels counted (ball: inside 0.85 r; background: beyond 1.25 r).
    """

    auc: float
    true_positive_rate: float
    false_positive_rate: float
    n_ball: int
    n_background: int

    def lines(self) -> list[str]:
        """Human-readable summary lines."""
        return [
            f"ball pixels {self.n_ball}, background pixels {self.n_background}",
            f"ROC AUC {self.auc:.4f}",
            f"at the threshold: true positives {100 * self.true_positive_rate:.2f} %, "
            f"false positives {100 * self.false_positive_rate:.3f} %",
        ]


def _split_pixels(image: np.ndarray, mark: tuple[float, float, float]):
    """Ball (n, 3) and background (m, 3) pixels of an image (h, w, 3) for a circle (x, y, r)."""
    x, y, r = mark
    h, w = image.shape[:2]
    rows, cols = np.ogrid[0:h, 0:w]
    dist2 = (cols - x) ** 2 + (rows - y) ** 2
    return image[dist2 <= (0.85 * r) ** 2], image[dist2 >= (1.25 * r) ** 2]


def _auc(ball_scores: np.ndarray, background_scores: np.ndarray) -> float:
    """Mann-Whitney estimate of P(score_ball > score_background), ties counted half."""
    scores = np.concatenate([ball_scores, background_scores])
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    mid = first + (counts - 1) / 2.0 + 1.0
    ranks[order] = np.repeat(mid, counts)
    n1, n0 = len(ball_scores), len(background_scores)
    return float((ranks[:n1].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def separation_report(model: ColourModel, images, marks, rng=None) -> SeparationReport:
    """Score ``model`` on BGR images (list of (h, w, 3) uint8) with circles (x, y, r) px."""
    rng = np.random.default_rng(0) if rng is None else rng
    ball, background = zip(*(_split_pixels(i, m) for i, m in zip(images, marks)))
    ball, background = np.concatenate(ball), np.concatenate(background)
    if len(background) > 200_000:  # the AUC needs no more than this
        background = background[rng.choice(len(background), 200_000, replace=False)]
    d_ball, d_bg = model.mahalanobis(ball), model.mahalanobis(background)
    big = 1e6  # too dark pixels rank last, tied
    auc = _auc(-np.minimum(d_ball, big), -np.minimum(d_bg, big))
    return SeparationReport(
        auc=auc,
        true_positive_rate=float(np.mean(d_ball < model.max_mahalanobis)),
        false_positive_rate=float(np.mean(d_bg < model.max_mahalanobis)),
        n_ball=len(ball),
        n_background=len(background),
    )


def fit_colour_model(images, marks, coverage: float = 0.995,
                     min_intensity_dn: float = 12.0) -> ColourModel:
    """Learn the ball colour from BGR images (list of (h, w, 3) uint8) and circles (x, y, r) px.

    The Gaussian is fitted to the pixels inside 0.85 r, trimmed twice of pixels beyond 3 sigma
    (seams, highlights, a sloppy mark); the threshold is 1.5 times the distance that keeps
    ``coverage`` of the kept pixels (and at least 4): dark pixels have noisier chroma than the
    bright ones that dominate the fit, and a ball with holes is harder to outline.
    """
    pixels = np.concatenate([_split_pixels(i, m)[0] for i, m in zip(images, marks)])
    rg, intensity = chroma_rg(pixels)
    rg = rg[intensity >= min_intensity_dn]
    if len(rg) < 50:
        raise ValueError("fewer than 50 bright ball pixels inside the marks")
    keep = np.ones(len(rg), bool)
    for _ in range(3):
        mean = rg[keep].mean(axis=0)
        cov = np.cov(rg[keep].T) + np.eye(2) * 1e-8
        diff = rg - mean
        d = np.sqrt(np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff))
        keep = d < 3.0
    threshold = 1.5 * float(np.quantile(d[keep], coverage))
    return ColourModel(mean, cov, max(threshold, 4.0), min_intensity_dn)


def save_colour_model(path: Path, model: ColourModel, ball: str,
                      report: SeparationReport | None = None) -> None:
    """Write ``model`` as versioned YAML; the report goes along for information."""
    data = {
        "format": FORMAT,
        "version": VERSION,
        "ball": ball,
        "mean_rg": [float(v) for v in model.mean_rg],
        "cov_rg": [[float(v) for v in row] for row in model.cov_rg],
        "max_mahalanobis": float(model.max_mahalanobis),
        "min_intensity_dn": float(model.min_intensity_dn),
    }
    if report is not None:
        data["report"] = {"auc": report.auc, "true_positive_rate": report.true_positive_rate,
                          "false_positive_rate": report.false_positive_rate}
    header = "# Ball colour model (ballbal train-ball): Gaussian in normalized rg chromaticity.\n"
    Path(path).write_text(header + yaml.safe_dump(data, sort_keys=False))


_KEYS = {"format", "version", "ball", "mean_rg", "cov_rg", "max_mahalanobis", "min_intensity_dn",
         "report"}


def _number_array(path, data, key, shape) -> np.ndarray:
    try:
        value = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(path, key, f"must be numbers of shape {shape}") from None
    if value.shape != shape or not np.all(np.isfinite(value)):
        raise ConfigError(path, key, f"must be finite numbers of shape {shape}, got {data[key]!r}")
    return value


def load_colour_model(path: Path) -> ColourModel:
    """Read a colour model file; any problem is a one-line :class:`ConfigError`."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(path, "", "must be a mapping of keys")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ConfigError(path, unknown[0], f"unknown key; allowed: {', '.join(sorted(_KEYS))}")
    for key in sorted(_KEYS - {"report"}):
        if key not in data:
            raise ConfigError(path, key, "missing")
    if data["format"] != FORMAT:
        raise ConfigError(path, "format", f"must be {FORMAT!r}, got {data['format']!r}")
    if data["version"] != VERSION:
        raise ConfigError(path, "version", f"must be {VERSION}, got {data['version']!r}")
    mean = _number_array(path, data, "mean_rg", (2,))
    cov = _number_array(path, data, "cov_rg", (2, 2))
    if not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() <= 0:
        raise ConfigError(path, "cov_rg", "must be symmetric positive definite")
    threshold = _number_array(path, data, "max_mahalanobis", ())
    if threshold <= 0:
        raise ConfigError(path, "max_mahalanobis", f"must be > 0, got {data['max_mahalanobis']}")
    dark = _number_array(path, data, "min_intensity_dn", ())
    if not 0 <= dark < 255:
        raise ConfigError(path, "min_intensity_dn", f"must be in [0, 255), got {dark}")
    return ColourModel(mean, cov, float(threshold), float(dark))


def colour_model_path(preset: Path) -> Path:
    """Where the colour model of a ball preset lives: ``balls/x.yaml`` -> ``balls/x.colour.yaml``."""
    preset = Path(preset)
    return preset.with_name(preset.stem + ".colour.yaml")
