"""Noise-gated linear experts: a first-step corrector that reads the photon-noise level off the image.

Why (measured on the held-out seeds, ``darkhole_ros/data/sac_policy.md``): a ridge
regression of the first-step labels fitted on noiseless observations is the strongest single
first-step corrector we have, but it exploits exact relations between the observation blocks
and amplifies photon noise, so at SNR 30 it leaves the dark hole brighter than no correction;
fitted on noisy observations it is robust but weaker noiseless. A linear map cannot be both,
so this member holds one ridge fit per noise level (the *experts*) and blends the two whose
level brackets the noise it measures in the science image.

Noise measurement: the focal-plane field is the Fourier transform of the Lyot-plane field,
so the coherent intensity ``|E|^2`` holds no spatial frequency above ``D / lambda`` (the
support of the pupil's autocorrelation; Goodman, *Introduction to Fourier Optics*, 3rd ed.,
sec. 6.3), i.e. ``1 / sampling`` cycles per pixel, while photon noise is white. The fraction of
the (Hann-windowed) dark-hole image power above ``band_margin / sampling`` cycles per pixel is
therefore a leakage floor when noiseless and grows as ``1 / SNR^2`` with noise. Measured on
34 000 first-step images (band margin 1.2): log10 of that fraction 1-50-99th percentiles
-8.7 / -7.6 / -6.6 noiseless, -6.5 / -6.0 / -5.7 at SNR 300, -5.6 / -5.1 / -4.7 at SNR 100,
-4.5 / -4.1 / -3.7 at SNR 30 and -3.6 / -3.1 / -2.7 at SNR 10.

Gate: the expert of level ``k`` sits at a node on that log10 fraction axis: the 99th
percentile for the noiseless expert, the 1st percentile for a noisy one (an image is blended
with an expert fitted for at least its noise); the weights interpolate linearly between
adjacent nodes and, beyond the noisiest node, fade out to the zero action (the EFC proposal
in the ``residual`` formulation) at one more node: outside the noise range it was fitted on,
the member proposes nothing rather than extrapolate.

Trust region: an output whose rms exceeds ``output_limit`` (calibrated as the 99th
percentile over the training images of every level) is scaled down linearly, to 0 at twice
that. Images unlike the training ones then get little correction instead of a large wrong
one. Measured on the ``physical`` FQPM model, which a ridge fitted on the ``ideal`` one reads
as a large aberration (output rms median 2.6 against 0.32): first-step median 1.13x PWP+EFC's
with the fade, 6.8x without; on the training bench, medians unchanged at every SNR.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["GatedLinearExperts", "band_filter", "check_levels", "dark_hole_box", "gate_nodes",
           "interpolation_weights", "log_out_of_band", "out_of_band_fraction", "ridge_fit"]


def dark_hole_box(mask: np.ndarray) -> tuple[list[int], list[int]]:
    """Row-major positions of a dark hole's pixels in its bounding box, and the box shape.

    The pixels are in ``image[mask]`` order, the order of the observation's image block.
    """
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise ValueError("dark_hole_box: empty dark hole")
    shape = [int(rows.max() - rows.min() + 1), int(cols.max() - cols.min() + 1)]
    return [int(i) for i in (rows - rows.min()) * shape[1] + (cols - cols.min())], shape


def band_filter(shape: tuple[int, int], band_cut: float,
                dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Hann window ``shape`` and the bool map of FFT bins above ``band_cut`` cycles per pixel."""
    ny, nx = shape
    window = torch.outer(torch.hann_window(ny + 2, periodic=False, dtype=dtype)[1:-1],
                         torch.hann_window(nx + 2, periodic=False, dtype=dtype)[1:-1])
    fy, fx = torch.fft.fftfreq(ny, dtype=dtype), torch.fft.fftfreq(nx, dtype=dtype)
    radius = torch.hypot(fy[:, None], fx[None, :])
    return window, radius > band_cut


def out_of_band_fraction(images: torch.Tensor, band_cut: float,
                         band: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(N,)`` fraction of the Hann-windowed power of ``images`` ``(N, ny, nx)`` above ``band_cut``.

    ``band_cut`` is a radial spatial frequency in cycles per pixel (Nyquist: 0.5); ``band``,
    :func:`band_filter`'s output for these images, saves recomputing it.
    """
    window, outside = band if band is not None else band_filter(images.shape[-2:], band_cut, images.dtype)
    power = torch.abs(torch.fft.fft2(images * window)) ** 2
    total = power.sum(dim=(-2, -1)).clamp_min(torch.finfo(images.dtype).tiny)
    return power[..., outside].sum(dim=-1) / total


def log_out_of_band(observations: torch.Tensor, pixel_index: torch.Tensor | list[int],
                    box_shape: tuple[int, int] | list[int], band_cut: float,
                    band: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(N,)`` log10 :func:`out_of_band_fraction` of the science images of observations.

    The image block (the first ``len(pixel_index)`` entries, the dark-hole pixels) is placed
    at ``pixel_index`` (:func:`dark_hole_box`) in a zero ``box_shape`` box.
    """
    pixel_index = torch.as_tensor(pixel_index, dtype=torch.long)
    rows, cols = (int(n) for n in box_shape)
    images = torch.zeros(len(observations), rows * cols, dtype=torch.float64)
    images[:, pixel_index] = observations[:, :len(pixel_index)].to(torch.float64)
    fraction = out_of_band_fraction(images.reshape(-1, rows, cols), band_cut, band)
    return torch.log10(fraction.clamp_min(1e-300))


def interpolation_weights(x: torch.Tensor, nodes: torch.Tensor) -> torch.Tensor:
    """``(N, K)`` piecewise-linear weights of ``x`` ``(N,)`` on ``K + 1`` increasing ``nodes``.

    Weight 1 on expert 0 below ``nodes[0]``, hat functions between nodes, and the last
    expert's weight falling to 0 at ``nodes[K]`` (the fade-out node; all weights 0 beyond).
    """
    x = x[:, None]
    falling = (nodes[1:] - x) / (nodes[1:] - nodes[:-1])          # 1 at node k, 0 at node k+1
    rising = torch.ones_like(falling)
    rising[:, 1:] = (x - nodes[:-2]) / (nodes[1:-1] - nodes[:-2])  # 0 at node k-1, 1 at node k
    return torch.clamp(torch.minimum(falling, rising), 0.0, 1.0)


def check_levels(snrs: list[float], fade_out_snr: float) -> None:
    """Raise ``ValueError`` unless ``snrs`` is ``inf``, then finite decreasing SNRs above
    ``fade_out_snr > 0``."""
    if len(snrs) < 2 or not np.isinf(snrs[0]) or snrs[0] < 0:
        raise ValueError(f"snrs: need the noiseless expert (.inf) first and at least one noisy one, "
                         f"got {snrs}")
    noisy = np.asarray(snrs[1:], dtype=float)
    if not np.all(np.isfinite(noisy)) or not np.all(np.diff(noisy) < 0) or not noisy[-1] > 0:
        raise ValueError(f"snrs: the noisy levels must be finite, positive and decreasing, got {snrs}")
    if not 0 < fade_out_snr < noisy[-1]:
        raise ValueError(f"fade_out_snr: must be in (0, {noisy[-1]}), below the noisiest expert's SNR, "
                         f"got {fade_out_snr}")


def gate_nodes(log_fractions: list[np.ndarray], snrs: list[float], fade_out_snr: float) -> list[float]:
    """Gate nodes from the log10 out-of-band fractions of each expert's training images.

    Parameters
    ----------
    log_fractions : list of ndarray
        Per expert, noiseless first (``snrs[0] = inf``), then decreasing SNR.
    snrs : list of float
        The experts' SNRs.
    fade_out_snr : float
        SNR at which the member's output has faded to 0, below the noisiest expert's; its
        node is placed by the ``1 / SNR^2`` law from the noisiest node.

    Raises
    ------
    ValueError
        When the nodes are not strictly increasing (noise levels the gate cannot tell apart).
    """
    check_levels(snrs, fade_out_snr)
    if len(log_fractions) != len(snrs) or min(len(values) for values in log_fractions) == 0:
        raise ValueError("gate_nodes: need the out-of-band fractions of every expert's images")
    nodes = [float(np.percentile(log_fractions[0], 99))]
    nodes += [float(np.percentile(values, 1)) for values in log_fractions[1:]]
    nodes.append(nodes[-1] + 2.0 * float(np.log10(snrs[-1] / fade_out_snr)))
    if not np.all(np.diff(nodes) > 0):
        raise ValueError(f"gate_nodes: noise levels {snrs} overlap in out-of-band power (nodes {nodes})")
    return nodes


def ridge_fit(features: np.ndarray, targets: np.ndarray, weights: np.ndarray,
              regularisation: float, chunk: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """Weighted ridge regression ``min sum_i w_i |W x_i + b - y_i|^2 + lambda tr(G)/(n+1) |[W b]|^2``.

    ``G`` is the weighted Gram matrix of ``[x 1]``. A per-sample quadratic metric ``F F^T``
    common to all samples (as :func:`~darkhole_ros.rl.bc.contrast_metric`'s) leaves the
    solution unchanged, so only its per-sample weights enter.

    Returns
    -------
    tuple of ndarray
        ``W (n_out, n_in)`` and ``b (n_out,)``.
    """
    features = np.asarray(features)
    targets = np.asarray(targets, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if not len(features) == len(targets) == len(weights) or len(features) < 2:
        raise ValueError("ridge_fit: needs as many features, targets and weights, at least 2")
    n_in = features.shape[1]
    gram, right = np.zeros((n_in + 1, n_in + 1)), np.zeros((n_in + 1, targets.shape[1]))
    for start in range(0, len(features), chunk):
        rows = slice(start, start + chunk)
        design = np.empty((len(features[rows]), n_in + 1))
        design[:, :n_in] = features[rows]
        design[:, n_in] = 1.0
        weighted = design * weights[rows, None]
        gram += weighted.T @ design
        right += weighted.T @ targets[rows]
    gram += regularisation * np.trace(gram) / (n_in + 1) * np.eye(n_in + 1)
    solution = np.linalg.solve(gram, right)
    return solution[:n_in].T, solution[n_in]


class GatedLinearExperts(torch.nn.Module):
    """Linear experts on selected observation entries, blended by the image's noise level.

    Parameters
    ----------
    n_actuators : int
        Output size (pre-tanh action).
    columns : list of int
        Observation entries the experts read (standardised with the ``offset`` and ``scale``
        buffers).
    pixel_index : list of int
        Row-major position, in a ``box_shape`` box, of each dark-hole pixel of the
        observation's image block (its first ``len(pixel_index)`` entries).
    box_shape : list of int
        ``(rows, cols)`` of the dark hole's bounding box.
    band_cut : float
        Spatial frequency [cycles/px] above which image power counts as noise.
    nodes : list of float
        ``n_experts + 1`` increasing log10 out-of-band fractions (:func:`gate_nodes`).
    output_limit : float
        Output rms (pre-tanh action units) above which the output is faded (module docstring);
        ``inf`` disables the fade.
    """

    def __init__(self, n_actuators: int, columns: list[int], pixel_index: list[int],
                 box_shape: list[int], band_cut: float, nodes: list[float],
                 output_limit: float = float("inf")) -> None:
        super().__init__()
        if len(nodes) < 2 or not np.all(np.diff(nodes) > 0):
            raise ValueError(f"nodes: need at least 2 increasing values, got {nodes}")
        box_size = int(np.prod(box_shape)) if len(box_shape) == 2 else 0
        if not pixel_index or not 0 <= min(pixel_index) <= max(pixel_index) < box_size:
            raise ValueError(f"pixel_index: must index a {box_shape} box, got {len(pixel_index)} entries")
        if not columns or min(columns) < 0 or not 0.0 < band_cut < 0.5 * np.sqrt(2.0):
            raise ValueError(f"columns and band_cut: need observation entries and a band cut in (0, 0.71) "
                             f"cycles/px, got {len(columns)} columns and {band_cut}")
        if not output_limit > 0:
            raise ValueError(f"output_limit: must be > 0, got {output_limit}")
        self.init_kwargs: dict[str, Any] = {
            "n_actuators": int(n_actuators), "columns": [int(c) for c in columns],
            "pixel_index": [int(i) for i in pixel_index], "box_shape": [int(s) for s in box_shape],
            "band_cut": float(band_cut), "nodes": [float(v) for v in nodes],
            "output_limit": float(output_limit)}
        self.output_limit = float(output_limit)
        n_experts, n_columns = len(nodes) - 1, len(columns)
        self.band_cut, self.box_shape = float(band_cut), tuple(int(s) for s in box_shape)
        self.register_buffer("columns", torch.as_tensor(columns, dtype=torch.long))
        self.register_buffer("pixel_index", torch.as_tensor(pixel_index, dtype=torch.long))
        self.register_buffer("nodes", torch.as_tensor(nodes, dtype=torch.float32))
        self.register_buffer("offset", torch.zeros(n_columns))
        self.register_buffer("scale", torch.ones(n_columns))
        self.register_buffer("weight", torch.zeros(n_experts, n_actuators, n_columns))
        self.register_buffer("bias", torch.zeros(n_experts, n_actuators))
        self._band = band_filter(self.box_shape, self.band_cut)

    def set_experts(self, standardisation: np.ndarray, experts: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Load ``(offset, scale)`` ``(2, n_columns)`` and one ``(W, b)`` per expert."""
        if len(experts) != len(self.weight):
            raise ValueError(f"experts: expected {len(self.weight)}, got {len(experts)}")
        with torch.no_grad():
            self.offset.copy_(torch.as_tensor(standardisation[0], dtype=torch.float32))
            self.scale.copy_(torch.as_tensor(standardisation[1], dtype=torch.float32))
            for k, (weight, bias) in enumerate(experts):
                self.weight[k].copy_(torch.as_tensor(weight, dtype=torch.float32))
                self.bias[k].copy_(torch.as_tensor(bias, dtype=torch.float32))

    def log_out_of_band(self, observations: torch.Tensor) -> torch.Tensor:
        """``(N,)`` log10 out-of-band power fraction of the observations' science images."""
        return log_out_of_band(observations, self.pixel_index, self.box_shape, self.band_cut, self._band)

    def gate(self, observations: torch.Tensor) -> torch.Tensor:
        """``(N, n_experts)`` expert weights (sum 1 up to the noisiest node, 0 past the last)."""
        return interpolation_weights(self.log_out_of_band(observations),
                                     self.nodes.to(torch.float64)).to(observations.dtype)

    def blend(self, observations: torch.Tensor) -> torch.Tensor:
        """``(N, n_act)`` gated mean of the experts' outputs, before the trust-region fade."""
        gate = self.gate(observations)
        standardised = (observations[:, self.columns] - self.offset) / self.scale
        output = torch.zeros(len(observations), self.weight.shape[1], dtype=observations.dtype)
        for k in torch.nonzero(gate.abs().sum(dim=0) > 0).flatten().tolist():  # at most 2 per image
            output += gate[:, k:k + 1] * (standardised @ self.weight[k].T + self.bias[k])
        return output

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        output = self.blend(observations)
        rms = torch.sqrt(torch.mean(output**2, dim=1, keepdim=True))
        return output * torch.clamp(2.0 - rms / self.output_limit, 0.0, 1.0)
