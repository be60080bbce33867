"""torchpose.ops.conv: 'same' correlation by FFT and directly, against a loop of cv2.filter2D."""

import math

import cv2
import numpy as np
import pytest
import torch

from torchpose.ops.conv import AUTO_FFT_MIN_TAPS, FilterBank, correlate, fft_size

METHODS = ["fft", "direct"]


def filter2d_reference(images: torch.Tensor, kernels: torch.Tensor) -> np.ndarray:
    """Loop of cv2.filter2D (zero border, anchor ((kw-1)//2, (kh-1)//2)) over frames, filters and group channels."""
    imgs = images.double().numpy()
    T, C, H, W = imgs.shape
    k = kernels.double().numpy()
    if k.ndim == 3:
        k = k[:, None]
        G = C
    else:
        G = C // k.shape[1]
    Fn, Cg, kh, kw = k.shape
    Fg = Fn // G
    out = np.zeros((T, Fn, H, W))
    anchor = ((kw - 1) // 2, (kh - 1) // 2)
    for t in range(T):
        for f in range(Fn):
            g = f // Fg
            for c in range(Cg):
                out[t, f] += cv2.filter2D(
                    imgs[t, g * Cg + c], -1, k[f, c], anchor=anchor, borderType=cv2.BORDER_CONSTANT
                )
    return out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("ksize", [(5, 5), (3, 7), (4, 6), (1, 1), (21, 21)])
def test_depthwise_matches_filter2d(method, ksize):
    g = torch.Generator().manual_seed(0)
    images = torch.rand(2, 3, 23, 29, generator=g)
    kernels = torch.randn(6, *ksize, generator=g)  # 2 kernels per channel
    out = correlate(images, kernels, method=method)
    assert out.shape == (2, 6, 23, 29)
    np.testing.assert_allclose(out.numpy(), filter2d_reference(images, kernels), atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize("method", METHODS)
def test_full_and_grouped_layouts(method):
    g = torch.Generator().manual_seed(1)
    images = torch.rand(2, 4, 19, 17, generator=g)
    full = torch.randn(3, 4, 5, 7, generator=g)  # every filter reads all 4 channels
    np.testing.assert_allclose(
        correlate(images, full, method=method).numpy(), filter2d_reference(images, full), atol=3e-5
    )
    grouped = torch.randn(6, 2, 5, 5, generator=g)  # 2 groups of 2 channels, 3 filters each
    np.testing.assert_allclose(
        correlate(images, grouped, method=method).numpy(), filter2d_reference(images, grouped), atol=3e-5
    )


def test_single_channel_many_filters_and_large_kernel():
    g = torch.Generator().manual_seed(2)
    images = torch.rand(1, 1, 40, 50, generator=g)
    kernels = torch.rand(5, 31, 31, generator=g)
    ref = filter2d_reference(images, kernels)
    for method in METHODS:
        np.testing.assert_allclose(correlate(images, kernels, method=method).numpy(), ref, rtol=1e-4, atol=1e-3)


def test_delta_gives_flipped_kernel_anchored_at_centre():
    img = torch.zeros(1, 1, 9, 9)
    img[0, 0, 4, 4] = 1.0
    k = torch.arange(15.0).reshape(1, 3, 5)
    for method in METHODS:
        out = correlate(img, k, method=method)[0, 0]
        # out[y, x] = k[4 - y + 1, 4 - x + 2]: the kernel flipped, centred at (4, 4)
        np.testing.assert_allclose(out[3:6, 2:7].numpy(), np.flip(k[0].numpy(), (0, 1)), atol=1e-5)
        assert float(out.abs().sum()) == pytest.approx(float(k.sum()), rel=1e-5)


def test_zero_padding_at_corner():
    img = torch.ones(1, 1, 10, 12)
    k = torch.ones(1, 5, 5)
    for method in METHODS:
        out = correlate(img, k, method=method)[0, 0]
        assert float(out[0, 0]) == pytest.approx(9.0, abs=1e-4)  # 3x3 of the 5x5 window inside
        assert float(out[5, 6]) == pytest.approx(25.0, abs=1e-4)


def test_float64_precision():
    g = torch.Generator().manual_seed(3)
    images = torch.rand(1, 2, 16, 21, generator=g, dtype=torch.float64)
    kernels = torch.randn(4, 7, 7, generator=g, dtype=torch.float64)
    out = correlate(images, kernels, method="fft")
    assert out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy(), filter2d_reference(images, kernels), atol=1e-10)


def test_filter_bank_reuse_chunking_and_out():
    g = torch.Generator().manual_seed(4)
    kernels = torch.randn(12, 2, 9, 9, generator=g)  # groups of 2 channels out of 6
    a, b = torch.rand(3, 6, 30, 33, generator=g), torch.rand(3, 6, 30, 33, generator=g)
    bank = FilterBank(kernels, (30, 33), channels=6, method="fft")
    tiny = FilterBank(kernels, (30, 33), channels=6, method="fft", max_elements=1)  # one map per chunk
    ref_a, ref_b = filter2d_reference(a, kernels), filter2d_reference(b, kernels)
    np.testing.assert_allclose(bank(a).numpy(), ref_a, atol=5e-5)
    np.testing.assert_allclose(bank(b).numpy(), ref_b, atol=5e-5)
    np.testing.assert_allclose(tiny(a).numpy(), ref_a, atol=5e-5)
    out = torch.full((3, 12, 30, 33), float("nan"))
    assert bank(a, out=out) is out
    np.testing.assert_allclose(out.numpy(), ref_a, atol=5e-5)


def test_auto_method_and_fft_size():
    small = FilterBank(torch.rand(2, 5, 5), (20, 20))
    big = FilterBank(torch.rand(2, 31, 31), (20, 20))
    assert small.method == "direct" and big.method == "fft" and 31 * 31 >= AUTO_FFT_MIN_TAPS > 25
    P, Q = fft_size((240, 320), (45, 45))
    assert P >= 240 + 22 and Q >= 320 + 22
    for n in (P, Q):
        for p in (2, 3, 5):
            while n % p == 0:
                n //= p
        assert n == 1


def test_filter_bank_default_channels():
    full = torch.rand(2, 3, 5, 5)
    images = torch.rand(1, 3, 12, 12)
    np.testing.assert_allclose(
        FilterBank(full, (12, 12), method="fft")(images).numpy(), filter2d_reference(images, full), atol=2e-5
    )
    assert FilterBank(torch.rand(2, 5, 5), (12, 12)).channels == 1


def test_empty_batch():
    out = correlate(torch.rand(0, 1, 8, 8), torch.rand(3, 5, 5), method="fft")
    assert out.shape == (0, 3, 8, 8)


def test_bad_inputs():
    img = torch.rand(1, 3, 10, 10)
    with pytest.raises(ValueError):
        correlate(img[0], torch.rand(3, 3, 3))  # not 4-D
    with pytest.raises(ValueError):
        correlate(img, torch.rand(4, 3, 3))  # F not a multiple of C
    with pytest.raises(ValueError):
        correlate(img, torch.rand(4, 2, 3, 3))  # C not divisible by 2
    with pytest.raises(ValueError):
        correlate(img, torch.rand(3, 3))  # 2-D kernels
    with pytest.raises(ValueError):
        correlate(img, torch.rand(3, 3, 3), method="winograd")
    with pytest.raises(TypeError):
        correlate(img.to(torch.uint8), torch.rand(3, 3, 3))
    bank = FilterBank(torch.rand(3, 5, 5), (10, 10), channels=3)
    with pytest.raises(ValueError):
        bank(torch.rand(1, 3, 11, 10))  # other image size
    with pytest.raises(ValueError):
        bank(torch.rand(1, 1, 10, 10))  # other channel count


@pytest.mark.parametrize("method", ["fft", "direct"])
def test_used_filters_match_the_full_bank(method):
    """``used`` computes only the leading filters of each channel group (the rest is ``fill``)."""
    g = torch.Generator().manual_seed(4)
    images = torch.rand(2, 3, 20, 23, generator=g)
    kernels = torch.rand(3 * 4, 7, 7, generator=g)
    full = FilterBank(kernels, (20, 23), channels=3, method=method)(images)
    part = FilterBank(kernels, (20, 23), channels=3, method=method, used=[4, 1, 0], fill=-math.inf)(images)
    assert torch.allclose(part[:, :5], full[:, :5], atol=1e-5)
    assert torch.isneginf(part[:, 5:8]).all() and torch.isneginf(part[:, 8:]).all()
    with pytest.raises(ValueError, match="used"):
        FilterBank(kernels, (20, 23), channels=3, used=[5, 1, 0])
    assert FilterBank(kernels, (20, 23), channels=3, used=[4, 4, 4]).used is None


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("stride", [2, 3])
@pytest.mark.parametrize("layout", ["depthwise", "grouped", "full"])
def test_strided_bank_is_the_full_output_at_every_stride_th_pixel(method, stride, layout):
    """A strided bank (the FFT spectrum folded onto itself) gives cv2.filter2D's output at (s y, s x)."""
    g = torch.Generator().manual_seed(5)
    H, W = 23, 30  # sizes that are not multiples of the stride
    if layout == "depthwise":
        images, kernels = torch.rand(2, 3, H, W, generator=g), torch.randn(6, 9, 7, generator=g)
    elif layout == "grouped":
        images, kernels = torch.rand(2, 4, H, W, generator=g), torch.randn(4, 2, 5, 5, generator=g)
    else:
        images, kernels = torch.rand(2, 3, H, W, generator=g), torch.randn(2, 3, 11, 11, generator=g)
    bank = FilterBank(kernels, (H, W), channels=images.shape[1], method=method, stride=stride)
    out = bank(images)
    ref = filter2d_reference(images, kernels)[..., ::stride, ::stride]
    assert out.shape == ref.shape == (2, kernels.shape[0], -(-H // stride), -(-W // stride))
    np.testing.assert_allclose(out.numpy(), ref, atol=3e-5, rtol=1e-4)
    if method == "fft":
        P, Q = bank.fft_shape
        assert P % stride == 0 and Q % stride == 0


def test_strided_bank_keeps_used_fill_out_and_checks_stride():
    g = torch.Generator().manual_seed(6)
    images = torch.rand(3, 3, 20, 23, generator=g)
    kernels = torch.rand(3 * 4, 15, 15, generator=g)
    full = FilterBank(kernels, (20, 23), channels=3, method="fft")(images)
    bank = FilterBank(
        kernels, (20, 23), channels=3, method="fft", used=[4, 1, 0], fill=-math.inf, stride=2, max_elements=1 << 10
    )  # a small budget: several chunks of frames and filters
    out = torch.empty(3, 12, 10, 12)
    assert bank(images, out=out) is out
    assert torch.allclose(out[:, :5], full[:, :5, ::2, ::2], atol=1e-5)
    assert torch.isneginf(out[:, 5:]).all()
    with pytest.raises(ValueError, match="out"):
        bank(images, out=torch.empty(3, 12, 20, 23))
    with pytest.raises(ValueError, match="stride"):
        FilterBank(kernels, (20, 23), channels=3, stride=0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("stride", [1, 2])
def test_pad_value_is_a_constant_border(method, stride):
    """``pad_value=v`` equals cv2.filter2D on the image framed by ``v`` (wider than the kernel), cropped back."""
    g = torch.Generator().manual_seed(7)
    H, W, v = 21, 26, 16.0
    images = torch.rand(2, 2, H, W, generator=g) * 16
    kernels = torch.rand(6, 15, 13, generator=g)
    m = 9  # frame width > kernel half-size
    framed = torch.nn.functional.pad(images, (m, m, m, m), value=v)
    ref = filter2d_reference(framed, kernels)[..., m : m + H, m : m + W][..., ::stride, ::stride]
    out = FilterBank(kernels, (H, W), channels=2, method=method, stride=stride, pad_value=v)(images)
    np.testing.assert_allclose(out.numpy(), ref, atol=2e-3, rtol=1e-5)
    zero = FilterBank(kernels, (H, W), channels=2, method=method, stride=stride)(images)
    assert (zero - out).abs().max() > 1.0  # the border value is used (near the edges)


def _bank_case(layout: str, T: int, H: int, W: int, used: list[int], g: torch.Generator):
    """``(images (T, 3, H, W), kernels, FilterBank kwargs)``: 4 kernels per channel with ``used`` (depthwise),
    or 5 full 3-channel kernels."""
    if layout == "depthwise":
        return (
            torch.rand(T, 3, H, W, generator=g),
            torch.rand(3 * 4, 15, 15, generator=g),
            dict(channels=3, used=used, fill=-math.inf),
        )
    return torch.rand(T, 3, H, W, generator=g), torch.randn(5, 3, 13, 13, generator=g), dict(channels=3)


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("layout", ["depthwise", "full"])
def test_uncropped_output_is_a_view_of_the_same_values(stride, layout):
    """``crop=False`` gives the cropped output's values as a non-contiguous view of the inverse transforms'
    padded buffer (no copy), with chunked filters, ``used`` and ``pad_value``; the direct method ignores it."""
    g = torch.Generator().manual_seed(8)
    H, W = 20, 23
    images, kernels, kw = _bank_case(layout, 3, H, W, [4, 1, 0], g)
    for budget in (1 << 19, 1 << 9):  # one chunk of filters, or one filter per inverse transform
        bank = FilterBank(kernels, (H, W), method="fft", stride=stride, pad_value=2.0, max_elements=budget, **kw)
        ref = bank(images)
        view = bank(images, crop=False)
        assert view.shape == ref.shape and not view.is_contiguous()
        P, Q = bank.fft_shape
        assert view.stride()[-2:] == (Q // stride, 1)
        # on the CPU the buffer holds only the kept rows of each inverse transform (conv._inverse_rows)
        assert view.untyped_storage().nbytes() == view.shape[0] * view.shape[1] * view.shape[2] * (Q // stride) * 4
        assert torch.equal(torch.isneginf(view), torch.isneginf(ref))
        fin = torch.isfinite(ref)
        assert fin.any() and torch.allclose(view[fin], ref[fin], atol=1e-5)
    with pytest.raises(ValueError, match="crop"):
        bank(images, out=torch.empty_like(ref), crop=False)
    direct = FilterBank(kernels, (H, W), method="direct", stride=stride, **kw)
    d = direct(images, crop=False)
    assert d.is_contiguous() and torch.equal(torch.isneginf(d), torch.isneginf(ref))
    assert FilterBank(kernels, (H, W), method="fft", **kw)(images[:0], crop=False).shape == (0, kernels.shape[0], H, W)


@pytest.mark.parametrize("P,Q,s", [(24, 30, 2), (24, 30, 3), (20, 20, 4), (18, 42, 3), (12, 10, 2), (25, 35, 5)])
def test_fold_reads_the_aliases_of_the_full_spectrum(P, Q, s):
    """Alias (a, b) of the folded half spectrum's entry (u, v) is the full complex spectrum's entry
    (u + a P/s, v + b Q/s) (fft2, no Hermitian mirror needed there), for even and odd sizes."""
    from torchpose.ops.conv import fold_plan, fold_spectrum

    g = torch.Generator().manual_seed(9)
    x = torch.randn(2, 3, P, Q, generator=g, dtype=torch.float64)
    folded = fold_spectrum(torch.fft.rfft2(x), fold_plan(P, Q, s))
    full = torch.fft.fft2(x)
    Ps, Qs = P // s, Q // s
    n = Qs // 2 + 1
    assert folded.shape == (2, 3, s * s, Ps, n)
    for a in range(s):
        for b in range(s):
            ref = full[..., a * Ps : (a + 1) * Ps, b * Qs : b * Qs + n]
            assert torch.allclose(folded[:, :, a * s + b], ref, atol=1e-9), (a, b)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("stride", [1, 2])
def test_shift_and_divide_equal_the_output_shifted_and_divided(method, stride):
    """``shift``/``divide`` give exactly ``(out - shift) / divide`` (the same float operations, done as each
    chunk is copied out), filled filters keep ``fill``, and they cannot go with ``crop=False``."""
    g = torch.Generator().manual_seed(10)
    images = torch.rand(3, 3, 20, 23, generator=g)
    kernels = torch.rand(3 * 4, 15, 15, generator=g)
    shift, divide = torch.randn(12, generator=g), torch.rand(12, generator=g) + 0.5
    for budget in (1 << 19, 1 << 9):
        bank = FilterBank(
            kernels,
            (20, 23),
            channels=3,
            method=method,
            used=[4, 2, 0],
            fill=-math.inf,
            stride=stride,
            max_elements=budget,
        )
        plain = bank(images)
        got = bank(images, shift=shift, divide=divide)
        want = (plain - shift[None, :, None, None]) / divide[None, :, None, None]
        assert torch.equal(got, want)
        assert torch.equal(bank(images, shift=shift), plain - shift[None, :, None, None])
        assert torch.equal(bank(images, divide=divide), plain / divide[None, :, None, None])
        computed = torch.tensor([f % 4 < n for f, n in zip(range(12), [4] * 4 + [2] * 4 + [0] * 4)])
        assert torch.isneginf(got[:, ~computed]).all() and torch.isfinite(got[:, computed]).all()
    if method == "fft":
        with pytest.raises(ValueError, match="crop"):
            bank(images, crop=False, shift=shift)


@pytest.mark.parametrize("kh,kw,stride", [(7, 9, 1), (6, 5, 1), (1, 1, 1), (25, 24, 2)])
def test_kernel_spectra_are_those_of_the_rolled_kernel(kh, kw, stride):
    """The kernels are written straight to their wrapped places on the FFT canvas: the spectra are bit for bit
    conj(rfft2(roll(zero-padded kernel, (-ch, -cw)))), folded with a stride."""
    from torchpose.ops.conv import fft_size, fold_plan, fold_spectrum

    g = torch.Generator().manual_seed(kh * 100 + kw)
    k = torch.rand(3, 2, kh, kw, generator=g)
    bank = FilterBank(k, (31, 40), channels=2, method="fft", stride=stride)
    P, Q = fft_size((31, 40), (kh, kw), stride)
    padded = k.new_zeros(3, 2, P, Q)
    padded[..., :kh, :kw] = k
    want = torch.fft.rfft2(
        torch.roll(padded, shifts=(-((kh - 1) // 2), -((kw - 1) // 2)), dims=(-2, -1))
    ).conj_physical()
    if stride > 1:
        want = fold_spectrum(want, fold_plan(P, Q, stride, want.device)).reshape(
            3, -1, P // stride, (Q // stride) // 2 + 1
        ) / float(stride**2)
    assert torch.equal(bank.spectra, want)


def test_fft_on_an_image_smaller_than_half_its_kernel():
    """The FFT canvas holds the whole kernel even when the image is smaller than half of it (the kernel's
    quadrants are written to their wrapped places and must not overlap): same values as the direct method."""
    g = torch.Generator().manual_seed(5)
    img, k = torch.rand(2, 1, 5, 6, generator=g), torch.rand(3, 31, 29, generator=g)
    # a non-zero outside value: with zero padding, the taps that an overlap would lose only ever read zeros
    fft = FilterBank(k, (5, 6), channels=1, method="fft", pad_value=3.0)
    direct = FilterBank(k, (5, 6), channels=1, method="direct", pad_value=3.0)
    torch.testing.assert_close(fft(img), direct(img), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("layout", ["depthwise", "full"])
@pytest.mark.parametrize("size", [(33, 45), (21, 26)])
def test_column_major_spectra_give_the_row_major_results(stride, layout, size, monkeypatch):
    """On the CPU the kernel spectra are stored column-major (their products and inverse transforms run in
    that layout, so torch's irfft2 copies its input once less; the inverse is then split into its two passes,
    the real one on the kept rows only). Every output, cropped, uncropped, shifted
    and divided, is bit for bit what the same bank computes with row-major spectra when each spectrum's size
    is a multiple of 8 (33 x 45: 40 x 28 and 20 x 14 entries); otherwise a few entries per spectrum are rounded
    differently, because torch multiplies complex numbers in vectors of 8 and the last ``size % 8`` entries
    of each map, which are other entries in the other layout, one at a time (21 x 26: e.g. 27 x 17 and 15 x 9)."""
    import torchpose.ops.conv as conv

    g = torch.Generator().manual_seed(11)
    H, W = size
    images, kernels, kw = _bank_case(layout, 4, H, W, [4, 1, 2], g)
    shift = torch.rand(kernels.shape[0], generator=g)
    divide = 1.0 + torch.rand(kernels.shape[0], generator=g)

    def outputs(bank):
        return [bank(images), bank(images, crop=False), bank(images, shift=shift, divide=divide)]

    for budget in (1 << 19, 1 << 9):  # one chunk of filters, or one filter per inverse transform
        bank = FilterBank(kernels, (H, W), method="fft", stride=stride, pad_value=1.5, max_elements=budget, **kw)
        assert bank.spectra.stride(-2) == 1 and bank.spectra.stride(-1) == bank.spectra.shape[-2]
        new = outputs(bank)
        with monkeypatch.context() as m:
            m.setattr(conv, "_spectral_layout", lambda z: z.contiguous())
            m.setattr(
                conv, "_empty_spectral", lambda shape, dtype, device: torch.empty(shape, dtype=dtype, device=device)
            )
            row = FilterBank(kernels, (H, W), method="fft", stride=stride, pad_value=1.5, max_elements=budget, **kw)
            assert row.spectra.is_contiguous() and torch.equal(row.spectra, bank.spectra)
            old = outputs(row)
        for a, b in zip(new, old):
            assert a.shape == b.shape
            if size == (33, 45):
                assert torch.equal(a, b)
            else:
                assert torch.equal(torch.isneginf(a), torch.isneginf(b))
                fin = torch.isfinite(b)
                torch.testing.assert_close(a[fin], b[fin], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "P,Q,rows,n", [(33, 45, 21, 3), (40, 28, 40, 2), (27, 17, 1, 1), (64, 90, 50, 5), (15, 9, 8, 4)]
)
def test_inverse_rows_is_irfft2_on_the_kept_rows(P, Q, rows, n):
    """``irfft(_inverse_rows(y, rows), n=Q)`` is ``irfft2(y, s=(P, Q))[..., :rows, :]`` bit for bit for
    column-major half spectra (the layout the FFT banks use on the CPU), odd and even sizes."""
    from torchpose.ops.conv import _inverse_rows

    g = torch.Generator().manual_seed(P * Q)
    y = torch.randn(n, 2, Q // 2 + 1, P, dtype=torch.complex64, generator=g).transpose(-1, -2)
    assert y.stride(-2) == 1
    ref = torch.fft.irfft2(y, s=(P, Q))[..., :rows, :]
    z = _inverse_rows(y, rows)
    assert z.shape == (n, 2, rows, Q // 2 + 1)
    assert torch.equal(torch.fft.irfft(z, n=Q, dim=-1), ref)
    out = torch.empty(n, 2, rows, Q)
    torch.fft.irfft(z, n=Q, dim=-1, out=out)
    assert torch.equal(out, ref)


@pytest.mark.parametrize(
    "image,kernel", [((33, 45), (15, 15)), ((20, 23), (13, 8)), ((4, 5), (9, 11)), ((30, 31), (1, 6))]
)
def test_kernel_spectra_are_the_conjugate_rfft2_of_the_rolled_canvas(image, kernel):
    """The bank's kernel spectra (built by two 1-D passes over the canvas's non-zero rows only) are bit for
    bit ``conj(rfft2)`` of the kernel rolled so its anchor ``((kh - 1) // 2, (kw - 1) // 2)`` is at the origin
    of the ``(P, Q)`` canvas, also when the image is smaller than the kernel (``P`` = ``kh``)."""
    g = torch.Generator().manual_seed(sum(image) + sum(kernel))
    kh, kw = kernel
    k = torch.randn(5, 2, kh, kw, generator=g)
    bank = FilterBank(k, image, channels=2, method="fft")
    P, Q = bank.fft_shape
    canvas = torch.zeros(5, 2, P, Q)
    canvas[..., :kh, :kw] = k
    canvas = torch.roll(canvas, shifts=(-((kh - 1) // 2), -((kw - 1) // 2)), dims=(-2, -1))
    assert torch.equal(bank.spectra, torch.fft.rfft2(canvas).conj())
