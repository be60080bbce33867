"""'Same'-size 2-D correlation of image batches with filter banks, by FFT (cached spectra) or directly.

Alignment (both methods, zero padding outside the image)::

    out[t, f, y, x] = sum_{c in group(f)} sum_{i, j} image[t, c, y + i - ch, x + j - cw] * kernel[f, c, i, j]
    ch = (kh - 1) // 2,  cw = (kw - 1) // 2

i.e. correlation (no kernel flip) anchored at the kernel's centre pixel, the same as
``cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_CONSTANT)`` for odd kernels and as
``torch.nn.functional.conv2d`` with zero padding ``(ch, kh - 1 - ch)`` / ``(cw, kw - 1 - cw)``. Odd kernels are
recommended: for even ones the anchor is the upper-left of the central pixels, which is NOT cv2's default
anchor (``kh // 2``); pass ``anchor=(cw, ch)`` to ``cv2.filter2D`` to compare.

Kernel layouts (``images`` is ``(T, C, H, W)``):

* ``(F, C / G, kh, kw)``: grouped like ``conv2d(groups=G)`` with ``G = C / kernels.shape[1]``; output ``f``
  reads the input channels of group ``g = f // (F / G)``, i.e. channels ``[g C/G, (g + 1) C/G)``.
  ``(F, C, kh, kw)`` is the ordinary full correlation (``G = 1``).
* ``(F, kh, kw)``: every kernel reads ONE channel, ``c = f // (F / C)`` (``F`` a multiple of ``C``; for
  ``C = 1`` all kernels read the one channel). This is the chamfer layout: ``F = C x N`` with ``f = c N + n``.

The FFT path computes each input channel's spectrum once, multiplies by the kernel spectra (computed once per
:class:`FilterBank`) and inverts in chunks of filters (one huge call page-faults on the temporaries). The direct
path calls ``conv2d`` once per group (grouped ``conv2d`` with large kernels is pathologically slow on CPUs).

``stride=s`` gives the output at every ``s``-th pixel only, ``out[..., y, x]`` = the full output at ``(s y, s x)``,
exactly: with ``P``, ``Q`` multiples of ``s``, ``y[s m, s n] = IDFT_{P/s, Q/s}(sum_{a, b < s} Z[u + a P/s, v + b Q/s])
/ s^2`` for ``Z = X conj(K)``, so the kernel spectra are kept as their ``s x s`` aliases (read from the stored
half spectrum, conjugated past ``Q/2``), each output sums one product per alias (the work of one full product)
and its inverse FFT is ``s^2`` times smaller. The direct path uses ``conv2d(stride=s)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["correlate", "FilterBank", "fft_size", "AUTO_FFT_MIN_TAPS"]

#: ``method="auto"`` uses the FFT when a kernel has at least this many taps (``kh * kw``): direct ``conv2d`` wins
#: for small kernels, the FFT for large ones.
AUTO_FFT_MIN_TAPS = 13 * 13

_METHODS = ("auto", "fft", "direct")


def _good_size(n: int, multiple: int = 1) -> int:
    """Smallest integer >= n, a multiple of ``multiple``, whose prime factors are 2, 3, 5 (fast FFT lengths)."""
    n = max(int(n), 1)
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1 and n % multiple == 0:
            return n
        n += 1


def fft_size(image_size: tuple[int, int], kernel_size: tuple[int, int], stride: int = 1) -> tuple[int, int]:
    """Padded FFT size ``(P, Q)`` with no wrap-around in the 'same' output: ``P >= H + max(ch, kh - 1 - ch)``,
    and room for the kernel itself (``P >= kh``: an image smaller than half its kernel); multiples of ``stride``,
    so a strided output folds the spectrum exactly."""
    (H, W), (kh, kw) = image_size, kernel_size
    ch, cw = (kh - 1) // 2, (kw - 1) // 2
    return (
        _good_size(max(H + max(ch, kh - 1 - ch), kh), stride),
        _good_size(max(W + max(cw, kw - 1 - cw), kw), stride),
    )


def out_size(image_size: tuple[int, int], stride: int = 1) -> tuple[int, int]:
    """Output size of a correlation sampled every ``stride`` pixels: ``(ceil(H / s), ceil(W / s))``."""
    H, W = image_size
    return -(-int(H) // int(stride)), -(-int(W) // int(stride))


@dataclass(frozen=True)
class FoldPlan:
    """Where the ``s x s`` aliases of a folded half spectrum ``(P/s, (Q/s)//2 + 1)`` sit in the full half spectrum
    ``(P, Q/2 + 1)`` of a real ``(P, Q)`` image: alias ``(a, b)`` of entry ``(u, v)`` is entry
    ``(u + a P/s, v + b Q/s)``, read from its Hermitian mirror ``conj(X[(P - r) % P, Q - c])`` where the column
    ``c`` is past ``Q/2``. For each alias the columns split into one direct block and one mirrored block, so
    :func:`fold_spectrum` copies slices (and conjugates the mirrored ones), with no gather.

    Attributes:
        P, Q, s: full size and stride.
        blocks: per alias ``(a, b)`` in raster order: ``(direct columns, mirrored columns)``, each
            ``(first source column, count)``; mirrored blocks are read right to left.
        mirror_rows: ``(s, P/s)`` source rows of the mirrored blocks of each row alias ``a``.
    """

    P: int
    Q: int
    s: int
    blocks: tuple
    mirror_rows: Tensor

    def to(self, device) -> "FoldPlan":
        if self.mirror_rows.device == torch.device(device):
            return self
        return FoldPlan(self.P, self.Q, self.s, self.blocks, self.mirror_rows.to(device))


def fold_plan(P: int, Q: int, s: int, device=None) -> FoldPlan:
    """The :class:`FoldPlan` of a ``(P, Q)`` image folded every ``s`` pixels (``P``, ``Q`` multiples of ``s``)."""
    Ps, Qs = P // s, Q // s
    n = Qs // 2 + 1  # columns of the folded half spectrum
    blocks = []
    for _ in range(s):
        for b in range(s):
            c0 = b * Qs  # source column of v = 0
            direct = max(0, min(n, Q // 2 - c0 + 1))  # columns c <= Q/2 are read as they are
            blocks.append(((c0, direct), (Q - c0 - (n - 1), n - direct)))  # the rest: Q - c, right to left
    u = torch.arange(Ps, device=device)
    rows = torch.stack([(P - (u + a * Ps)) % P for a in range(s)])
    return FoldPlan(P, Q, s, tuple(blocks), rows)


def fold_spectrum(X: Tensor, plan: FoldPlan) -> Tensor:
    """``X`` ``(..., P, Q/2 + 1)`` half spectra -> ``(..., s*s, P/s, (Q/s)//2 + 1)`` aliases (see
    :class:`FoldPlan`): slices copied (mirrored ones flipped and conjugated), so exact; autograd follows."""
    s = plan.s
    Ps, Qs = plan.P // s, plan.Q // s
    n = Qs // 2 + 1
    rows = plan.mirror_rows.to(X.device)
    out = _empty_spectral((*X.shape[:-2], s * s, Ps, n), X.dtype, X.device)  # in the layout the products use
    for k, ((c0, nd), (m0, nm)) in enumerate(plan.blocks):
        a = k // s
        if nd:
            out[..., k, :, :nd] = X[..., a * Ps : (a + 1) * Ps, c0 : c0 + nd]
        if nm:
            out[..., k, :, nd:] = X[..., m0 : m0 + nm].index_select(-2, rows[a]).flip(-1).conj()
    return out


def _spectral_layout(z: Tensor) -> Tensor:
    """``z`` ``(..., P, Q')`` with the same values, column-major in its last two dims on the CPU (contiguous on
    other devices).

    torch's CPU inverse ``irfft2`` runs the transform along ``P`` first (MKL wants that axis innermost, so a
    row-major input is first copied into a transposed buffer), then the real transform along ``Q`` (its input
    copied again, since MKL's complex-to-real transform overwrites it). Spectra that are already column-major
    skip the first copy: 0.66 against 0.72-0.76 ms per 576 x 720 map without ``out=``, 0.72-0.75 against
    0.79-0.83 with it (2 maps per call, 2 threads), the same values bit for bit. The products ``X conj(K)`` that
    feed the inverse run in the layout of their operands, so the kernel spectra are stored this way and each
    image spectrum is transposed once (it serves every filter of its channel). The products are the same bit
    for bit when a map's size is a multiple of 8; otherwise torch computes the last ``size % 8`` entries of
    each map (other entries in the other layout) by its scalar path, which rounds complex products
    differently in the last bit."""
    if z.device.type != "cpu":
        return z if z.is_contiguous() else z.contiguous()
    if z.dim() < 2 or z.stride(-2) == 1:
        return z
    return z.transpose(-1, -2).contiguous().transpose(-1, -2)


def _inverse_rows(y: Tensor, rows: int) -> Tensor:
    """The first pass of ``torch.fft.irfft2(y)`` for column-major half spectra ``y`` ``(..., P, Q')`` (the
    complex inverse transform along ``P``), cut to its first ``rows`` rows: ``torch.fft.irfft(z, n=Q, dim=-1)``
    of the result equals ``torch.fft.irfft2(y, s=(P, Q))[..., :rows, :]`` bit for bit on the CPU (torch's CPU
    ``irfft2`` is these two passes, each normalised by its own length), without the real pass over the ``P -
    rows`` rows that the correlation's output never reads (the FFT canvas's padding). Per map, 2 threads:
    540 x 720 canvas, 480 rows kept, 2 maps a call, 0.58-0.64 ms against 0.65-0.74 for ``irfft2`` (both with
    ``out=``); 288 x 360, 240 rows, 10 maps, 0.141 against 0.160 ms (without ``out=``)."""
    return torch.fft.ifft(y, dim=-2)[..., :rows, :]


def _empty_spectral(shape: Sequence[int], dtype: torch.dtype, device) -> Tensor:
    """An uninitialised tensor of ``shape``, in the layout of :func:`_spectral_layout`."""
    shape = tuple(shape)
    if torch.device(device).type != "cpu" or len(shape) < 2:
        return torch.empty(shape, dtype=dtype, device=device)
    return torch.empty(shape[:-2] + (shape[-1], shape[-2]), dtype=dtype, device=device).transpose(-1, -2)


def _layout(kernels: Tensor, C: int) -> tuple[Tensor, int, int]:
    """Normalise kernels to ``(F, Cg, kh, kw)`` and return ``(kernels4, groups, filters_per_group)``."""
    if kernels.dim() == 3:
        Fn = kernels.shape[0]
        if C < 1 or Fn % C != 0:
            raise ValueError(f"correlate: (F, kh, kw) kernels need F a multiple of C; got F={Fn}, C={C}")
        return kernels[:, None], C, Fn // C
    if kernels.dim() == 4:
        Fn, Cg = kernels.shape[:2]
        if Cg < 1 or C % Cg != 0:
            raise ValueError(f"correlate: kernels (F, {Cg}, kh, kw) need C divisible by {Cg}, got C={C}")
        G = C // Cg
        if Fn % G != 0:
            raise ValueError(f"correlate: {G} channel groups need F divisible by {G}, got F={Fn}")
        return kernels, G, Fn // G
    raise ValueError(f"correlate: kernels must be (F, kh, kw) or (F, C/G, kh, kw), got {tuple(kernels.shape)}")


def _check_images(images: Tensor) -> None:
    if not isinstance(images, Tensor) or images.dim() != 4:
        raise ValueError(
            f"correlate: images must be a (T, C, H, W) tensor, got {getattr(images, 'shape', type(images))}"
        )
    if not images.is_floating_point():
        raise TypeError(f"correlate: images must be floating point, got {images.dtype}")


class FilterBank:
    """A bank of ``F`` kernels ready to correlate with ``(T, C, H, W)`` images of one size.

    For the FFT method the kernel spectra are computed once here (``(F, C/G, P, Q/2 + 1)`` complex; ~8 bytes per
    entry) and reused by every call.

    Args:
        kernels: ``(F, kh, kw)`` or ``(F, C/G, kh, kw)`` (see the module docstring for the channel groups).
        image_size: ``(H, W)`` of the images this bank will see.
        channels: ``C`` of the images; default: ``kernels.shape[1]`` for 4-D kernels (full correlation), 1 for
            3-D kernels.
        method: ``"auto"`` (FFT when ``kh * kw >= AUTO_FFT_MIN_TAPS``), ``"fft"`` or ``"direct"``.
        max_elements: FFT chunking budget: at most about this many complex entries per temporary
            (``T_chunk * F_chunk * P * (Q/2 + 1)``).
        used: optional ``(G,)``: only the first ``used[g]`` filters of each channel group are computed; the
            others are set to ``fill`` (e.g. the head's potentials, defined at one orientation of 12).
        fill: the value of the filters ``used`` leaves out.
        stride: output at every ``stride``-th pixel, ``(T, F, ceil(H / s), ceil(W / s))`` (see the module docstring).
        pad_value: the value of the images outside their borders (0 = zero padding, as the module docstring);
            e.g. a distance map padded with its truncation distance, without shifting the whole map by it first.

    Example:
        >>> bank = FilterBank(torch.ones(4, 5, 5), (32, 40), channels=2)
        >>> bank(torch.rand(3, 2, 32, 40)).shape
        torch.Size([3, 4, 32, 40])
    """

    def __init__(
        self,
        kernels: Tensor,
        image_size: tuple[int, int],
        channels: int | None = None,
        method: str = "auto",
        max_elements: int = 1 << 19,
        used: Sequence[int] | None = None,
        fill: float = 0.0,
        stride: int = 1,
        pad_value: float = 0.0,
    ):
        if method not in _METHODS:
            raise ValueError(f"correlate: method must be one of {_METHODS}, got {method!r}")
        if not isinstance(kernels, Tensor) or not kernels.is_floating_point():
            raise TypeError("correlate: kernels must be a floating-point tensor")
        if channels is None:
            channels = kernels.shape[1] if kernels.dim() == 4 else 1
        H, W = (int(v) for v in image_size)
        if H < 1 or W < 1:
            raise ValueError(f"correlate: bad image size {image_size}")
        self.kernels, self.groups, self.per_group = _layout(kernels, int(channels))
        self.channels = int(channels)
        self.image_size = (H, W)
        self.num_filters = self.kernels.shape[0]
        kh, kw = self.kernels.shape[-2:]
        self.kernel_size = (int(kh), int(kw))
        if method == "auto":
            method = "fft" if kh * kw >= AUTO_FFT_MIN_TAPS else "direct"
        self.method = method
        self.max_elements = int(max_elements)
        self.used = None
        self.fill = float(fill)
        self.pad_value = float(pad_value)
        self.stride = int(stride)
        if self.stride < 1:
            raise ValueError(f"correlate: stride must be >= 1, got {stride}")
        self.out_size = out_size((H, W), self.stride)
        if used is not None:
            u = [int(v) for v in used]
            if len(u) != self.groups or any(not 0 <= v <= self.per_group for v in u):
                raise ValueError(
                    f"correlate: used must give 0..{self.per_group} filters for each of the {self.groups} "
                    f"groups, got {list(used)}"
                )
            self.used = None if all(v == self.per_group for v in u) else u
        self.spectra: Tensor | None = None
        if method == "fft":
            P, Q = fft_size(self.image_size, self.kernel_size, self.stride)
            self.fft_shape = (P, Q)
            ch, cw = (kh - 1) // 2, (kw - 1) // 2
            k = self.kernels
            st = self.stride
            self.fold = fold_plan(P, Q, st, k.device) if st > 1 else None
            F_, Cg = k.shape[:2]
            ctype = torch.complex128 if k.dtype == torch.float64 else torch.complex64
            self.spectra = _empty_spectral((F_, Cg * st * st, P // st, (Q // st) // 2 + 1), ctype, k.device)
            # Kernel anchor (ch, cw) to the origin (the kernel rolled by (-ch, -cw) on the (P, Q) canvas, its four
            # quadrants written straight to their wrapped places); correlation = IFFT(X * conj(K)). A few kernels
            # at a time, so the canvases and spectra in flight stay small. rfft2 as its two passes: the real one
            # along Q on the canvas's kh non-zero rows only (rows [0, a) and [P - ch, P); the others' spectra
            # are zeros), the complex one along P (column-major on the CPU, as the spectra are stored): the same
            # values bit for bit, the transforms 1.7x faster per 540 x 720 canvas of a 101 x 101 kernel.
            a, b = kh - ch, kw - cw
            step = max(1, (1 << 22) // (Cg * P * Q))
            for f0 in range(0, F_, step):
                kc = k[f0 : f0 + step]
                rows = kc.new_zeros(kc.shape[:2] + (kh, Q))  # canvas rows [0, a), then rows [P - ch, P)
                rows[..., :a, :b] = kc[..., ch:, cw:]
                rows[..., :a, Q - cw :] = kc[..., ch:, :cw]
                rows[..., a:, :b] = kc[..., :ch, cw:]
                rows[..., a:, Q - cw :] = kc[..., :ch, :cw]
                r = torch.fft.rfft(rows, dim=-1)
                sp = _empty_spectral(kc.shape[:2] + (P, Q // 2 + 1), ctype, k.device)
                sp[..., :a, :] = r[..., :a, :]
                sp[..., a : P - ch, :] = 0
                sp[..., P - ch :, :] = r[..., a:, :]
                sp = torch.fft.fft(sp, dim=-2)
                torch.view_as_real(sp)[..., 1].neg_()  # the conjugate, in place
                if st > 1:
                    # a correlation sampled every s pixels = the (P/s, Q/s) inverse of the spectrum folded onto
                    # itself (its s x s aliases summed): the kernel spectra are kept as their aliases, so each
                    # output needs one product per alias (the same work as one full product) and an s^2 times
                    # smaller inverse FFT
                    sp = fold_spectrum(sp, self.fold).reshape(sp.shape[0], Cg * st * st, P // st, (Q // st) // 2 + 1)
                    sp = sp / float(st * st)
                self.spectra[f0 : f0 + sp.shape[0]] = sp

    def __call__(
        self,
        images: Tensor,
        out: Tensor | None = None,
        crop: bool = True,
        shift: Tensor | None = None,
        divide: Tensor | None = None,
    ) -> Tensor:
        """Correlate ``images`` ``(T, C, H, W)`` with the bank: ``(T, F, H, W)`` (written into ``out`` if given);
        with ``stride`` s, the correlation at every s-th pixel, ``(T, F, ceil(H / s), ceil(W / s))``
        (``out[..., y, x]`` = the full output at ``(s y, s x)``).

        ``shift``, ``divide`` ``(F,)`` (optional): filter ``f``'s output becomes ``(y - shift[f]) / divide[f]``,
        the same values as subtracting and dividing afterwards, but applied to each chunk as the FFT path copies
        it out of its inverse transforms (no extra passes over the output); filled filters (``used``) keep
        ``fill``. Not with ``crop=False``.

        ``crop=False`` (FFT method, no ``out``): the same values as a view into the inverse transforms' own
        ``(T, F, R, Q / s)`` output (``R`` = ``ceil(H / s)`` rows on the CPU, where the real pass runs on the kept
        rows only, :func:`_inverse_rows`; ``P / s`` elsewhere), not contiguous, without the copy into a
        ``(T, F, H, W)`` array; the direct method returns its contiguous output either way."""
        _check_images(images)
        T, C, H, W = images.shape
        if C != self.channels or (H, W) != self.image_size:
            raise ValueError(
                f"correlate: bank built for (T, {self.channels}, {self.image_size[0]}, {self.image_size[1]}) images, "
                f"got {tuple(images.shape)}"
            )
        Ho, Wo = self.out_size
        epilogue = None
        if shift is not None or divide is not None:
            vec = lambda v: (
                None
                if v is None
                else v.to(device=images.device, dtype=images.dtype).reshape(self.groups, self.per_group, 1, 1)
            )
            epilogue = (vec(shift), vec(divide))
        if not crop and self.method == "fft":
            if out is not None or epilogue is not None:
                raise ValueError("correlate: crop=False returns a view of its own buffer; pass no out, shift or divide")
            if T == 0 or self.num_filters == 0:
                return images.new_empty(T, self.num_filters, Ho, Wo)
            return self._fft(images, None)
        if out is None:
            out = images.new_empty(T, self.num_filters, Ho, Wo)
        elif out.shape != (T, self.num_filters, Ho, Wo) or not out.is_contiguous():
            raise ValueError(
                f"correlate: out must be contiguous {(T, self.num_filters, Ho, Wo)}, got {tuple(out.shape)}"
            )
        if T == 0 or self.num_filters == 0:
            return out
        kernels = self.kernels.to(device=images.device, dtype=images.dtype)
        if self.method == "direct":
            return self._direct(images, kernels, out, epilogue)
        return self._fft(images, out, epilogue)

    @staticmethod
    def _finish(dst: Tensor, src: Tensor, epilogue, g: slice, f: slice) -> None:
        """``dst = (src - shift) / divide`` for the (group, filter) block ``g, f`` (``epilogue`` or a copy).
        With ``src is dst`` (the direct path) in place, so autograd can follow it (``out=`` ops refuse)."""
        sh, dv = epilogue if epilogue is not None else (None, None)
        if sh is not None:
            if src is dst:
                dst.sub_(sh[g, f])
            else:
                torch.sub(src, sh[g, f], out=dst)
            src = dst
        if dv is not None:
            if src is dst:
                dst.div_(dv[g, f])
            else:
                torch.div(src, dv[g, f], out=dst)
        elif sh is None and dst is not src:
            dst.copy_(src)

    def _direct(self, images: Tensor, kernels: Tensor, out: Tensor, epilogue=None) -> Tensor:
        kh, kw = self.kernel_size
        ch, cw = (kh - 1) // 2, (kw - 1) // 2
        x = F.pad(images, (cw, kw - 1 - cw, ch, kh - 1 - ch), value=self.pad_value)
        Cg, Fg = kernels.shape[1], self.per_group
        for g in range(self.groups):  # one plain conv2d per channel group (never groups=G with large kernels)
            n = Fg if self.used is None else self.used[g]
            if n:
                dst = out[:, g * Fg : g * Fg + n]
                dst.copy_(F.conv2d(x[:, g * Cg : (g + 1) * Cg], kernels[g * Fg : g * Fg + n], stride=self.stride))
                if epilogue is not None:
                    self._finish(dst, dst, epilogue, g, slice(0, n))
            if n < Fg:
                out[:, g * Fg + n : (g + 1) * Fg] = self.fill
        return out

    def _fft(self, images: Tensor, out: Tensor | None, epilogue=None) -> Tensor:
        """The FFT correlation into ``out`` (cropped), or with ``out=None`` straight into one ``(T, F, R, Q/s)``
        buffer of the inverse transforms (``R`` rows, see :meth:`__call__`), returned as its ``[..., :H, :W]``
        view (``crop=False``): then the products run one frame at a time, so that every chunk of filters is a
        contiguous block of the buffer."""
        T, C, H, W = images.shape
        P, Q = self.fft_shape
        st = self.stride
        Ps, Qs = P // st, Q // st  # the inverse transforms' size (the full one without a stride)
        Q2 = Qs // 2 + 1
        Ho, Wo = self.out_size
        spectra = self._prepare_fft(images)
        G, Fg = self.groups, self.per_group
        Cm = self.kernels.shape[1] * st * st  # products summed per output: channel members x spectrum aliases
        S = spectra.view(G, Fg, Cm, Ps, Q2)
        cols = spectra.stride(-2) == 1 and Ps > 1
        per_map = Ps * Q2
        budget = self.max_elements
        padded = out is None
        t_chunk = max(1, min(T, budget // (P * (Q // 2 + 1) * max(1, C))))
        used = self.used
        rows = Ho if cols else Ps  # the inverse transforms' output rows that are kept
        buf = images.new_empty(T, G, Fg, rows, Qs) if padded else None
        for t0 in range(0, T, t_chunk):
            t1 = min(T, t0 + t_chunk)
            X = self._spectrum(images[t0:t1])
            for a in range(t0, t1) if padded else (t0,):  # frames [a, b) per product
                b = a + 1 if padded else t1
                nt = b - a
                Xa = X[a - t0 : b - t0]
                # Chunks of (groups x filters) within the budget; buffers reused across chunks.
                if Fg * nt * per_map <= budget:
                    g_chunk, f_chunk = max(1, min(G, budget // (Fg * nt * per_map))), Fg
                else:
                    g_chunk, f_chunk = 1, max(1, budget // (nt * per_map))
                if used is not None:  # groups with fewer computed filters: one group at a time
                    g_chunk = 1
                ybuf = X.new_empty(nt * g_chunk * f_chunk * per_map)
                rbuf = None if padded or cols else images.new_empty(nt * g_chunk * f_chunk * Ps * Qs)
                dst = buf[a:b] if padded else out[a:b].view(nt, G, Fg, Ho, Wo)
                for g0 in range(0, G, g_chunk):
                    g1 = min(G, g0 + g_chunk)
                    n_used = Fg if used is None else used[g0]
                    if n_used < Fg:
                        dst[:, g0, n_used:] = self.fill
                    for f0 in range(0, n_used, f_chunk):
                        f1 = min(n_used, f0 + f_chunk)
                        shape = (nt, g1 - g0, f1 - f0)
                        n = nt * (g1 - g0) * (f1 - f0)
                        # the products in the spectra's layout (column-major on the CPU, see _spectral_layout)
                        y = (
                            ybuf[: n * per_map].view(*shape, Q2, Ps).transpose(-1, -2)
                            if cols
                            else ybuf[: n * per_map].view(*shape, Ps, Q2)
                        )
                        torch.mul(Xa[:, g0:g1, None, 0], S[None, g0:g1, f0:f1, 0], out=y)
                        for c in range(1, Cm):  # channel-group members (e.g. 3 colours) x spectrum aliases
                            y.addcmul_(Xa[:, g0:g1, None, c], S[None, g0:g1, f0:f1, c])
                        if cols:  # the complex pass of irfft2, then its real pass on the output's rows only
                            z = _inverse_rows(y, Ho)
                            if padded:  # a contiguous block: one frame, and one group or all its filters
                                torch.fft.irfft(z, n=Qs, dim=-1, out=dst[:, g0:g1, f0:f1])
                            else:  # torch's out= costs one more copy; the result is copied out below anyway
                                r = torch.fft.irfft(z, n=Qs, dim=-1)
                                self._finish(dst[:, g0:g1, f0:f1], r[..., :Wo], epilogue, slice(g0, g1), slice(f0, f1))
                        elif padded:  # a contiguous block: one frame, and one group or all its filters
                            torch.fft.irfft2(y, s=(Ps, Qs), out=dst[:, g0:g1, f0:f1])
                        else:
                            r = rbuf[: n * Ps * Qs].view(*shape, Ps, Qs)
                            torch.fft.irfft2(y, s=(Ps, Qs), out=r)
                            self._finish(dst[:, g0:g1, f0:f1], r[..., :Ho, :Wo], epilogue, slice(g0, g1), slice(f0, f1))
        return buf.view(T, G * Fg, rows, Qs)[..., :Ho, :Wo] if padded else out

    def _prepare_fft(self, images: Tensor) -> Tensor:
        """The kernel spectra (and fold indices) on the images' device and complex type."""
        ctype = torch.complex128 if images.dtype == torch.float64 else torch.complex64
        if self.spectra.device != images.device or self.spectra.dtype != ctype:
            self.spectra = _spectral_layout(self.spectra.to(device=images.device, dtype=ctype))
        if self.stride > 1:
            self.fold = self.fold.to(images.device)
        return self.spectra

    def _spectrum(self, images: Tensor) -> Tensor:
        """``(t, G, Cm, P/s, (Q/s)//2 + 1)``: each channel's spectrum once (padded with ``pad_value``), folded
        into its ``s x s`` aliases with a stride."""
        P, Q = self.fft_shape
        st = self.stride
        H, W = self.image_size
        if self.pad_value != 0.0:
            X = torch.fft.rfft2(F.pad(images, (0, Q - W, 0, P - H), value=self.pad_value))
        else:
            X = torch.fft.rfft2(images, s=(P, Q))
        if st > 1:
            X = fold_spectrum(X, self.fold)
        X = X.reshape(images.shape[0], self.groups, self.kernels.shape[1] * st * st, P // st, (Q // st) // 2 + 1)
        return _spectral_layout(X)


def correlate(images: Tensor, kernels: Tensor, method: str = "auto", max_elements: int = 1 << 19) -> Tensor:
    """'Same'-size zero-padded correlation of ``images`` with a filter bank (see the module docstring).

    Args:
        images: ``(T, C, H, W)`` floating point.
        kernels: ``(F, kh, kw)`` (kernel ``f`` reads channel ``f // (F / C)``) or ``(F, C/G, kh, kw)``
            (grouped; ``(F, C, kh, kw)`` = full). Odd sizes recommended.
        method: ``"auto"`` | ``"fft"`` | ``"direct"``.
        max_elements: chunking budget of the FFT path.

    Returns:
        ``(T, F, H, W)`` responses, ``out[t, f, y, x] = sum image[t, c, y + i - ch, x + j - cw] * k[f, c, i, j]``.

    Example:
        >>> img = torch.zeros(1, 1, 5, 5); img[0, 0, 2, 2] = 1
        >>> k = torch.arange(9.0).reshape(1, 3, 3)
        >>> correlate(img, k, method="fft")[0, 0, 1:4, 1:4].round().tolist()  # flipped kernel (correlation)
        [[8.0, 7.0, 6.0], [5.0, 4.0, 3.0], [2.0, 1.0, 0.0]]
    """
    _check_images(images)
    if not isinstance(kernels, Tensor):
        raise TypeError("correlate: kernels must be a tensor")
    kernels = kernels.to(device=images.device, dtype=images.dtype)
    bank = FilterBank(kernels, images.shape[-2:], channels=images.shape[1], method=method, max_elements=max_elements)
    return bank(images)
