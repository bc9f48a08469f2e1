"""Snow, fog and frost: the API, and the comparison with the imagecorruptions reference.

Two comparisons. With common random numbers (both implementations fed the same legacy
`RandomState` stream and the reference's own frost textures) the outputs are the same image up to
rounding: this checks the parameters and the arithmetic. With our defaults (a `Generator` stream,
procedural frost textures) only the distributions can agree: the mean absolute change (MAC) and
the SSIM to the clean image, averaged over scenes and draws, must lie within the tolerances below.
"""

import importlib.util
import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest

from skyseg_edge.data import CORRUPTIONS, SEVERITIES, corrupt, generate_scene
from skyseg_edge.data.corruptions import FOG, FROST, SNOW, frost, plasma_fractal
from skyseg_edge.data.frost_textures import procedural_frost_textures, reference_frost_textures

#: The reference package (and with it scikit-image) comes with the test extras.
needs_reference = pytest.mark.skipif(
    importlib.util.find_spec("imagecorruptions") is None, reason="imagecorruptions is not installed"
)

#: Tolerances of the statistical comparison (ours vs reference, means over 3 scenes x draws).
#: MAC: relative; SSIM: absolute; or, where the draws vary more than that, 4 standard errors of
#: the mean paired difference (`SAMPLING_SE`). Fog's MAC varies by about 25% from draw to draw
#: (the fractal's mean over the image), hence its many draws on half-size images (a quarter of the
#: cost); frost uses our procedural textures, whose colour statistics match the reference
#: photographs' but whose patterns do not.
MAC_REL_TOL = {"snow": 0.05, "fog": 0.05, "frost": 0.05}
SSIM_ABS_TOL = {"snow": 0.02, "fog": 0.02, "frost": 0.02}
SAMPLING_SE = 4.0
DRAWS = {"snow": 2, "fog": 40}
SSIM_DRAWS = 2
#: Image size for each corruption's statistical comparison (height, width).
COMPARE_HW = {"snow": (400, 600), "fog": (200, 300), "frost": (400, 600)}


def _reference():
    if not hasattr(np, "float_"):
        np.float_ = np.float64  # numpy 2 removed it; the reference's fog still uses it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pytest.importorskip("imagecorruptions")


@pytest.fixture(scope="module")
def images():
    """Leader captures (600x400) of three synthetic test scenes."""
    scenes = [generate_scene(0, 2_000_000 + i) for i in range(3)]
    return [cv2.resize(s.image, (600, 400), interpolation=cv2.INTER_AREA) for s in scenes]


def test_parameters_are_imagenet_c_s():
    assert SNOW[0] == (0.1, 0.3, 3, 0.5, 10, 4, 0.8) and SNOW[4] == (0.55, 0.3, 2.5, 0.85, 12, 12, 0.55)
    assert FOG == ((1.5, 2), (2.0, 2), (2.5, 1.7), (2.5, 1.5), (3.0, 1.4))
    assert FROST == ((1, 0.4), (0.8, 0.6), (0.7, 0.7), (0.65, 0.7), (0.6, 0.75))
    assert CORRUPTIONS == ("snow", "fog", "frost") and SEVERITIES == (1, 2, 3, 4, 5)


@pytest.mark.parametrize("name", CORRUPTIONS)
@pytest.mark.parametrize("hw", [(400, 600), (37, 53), (300, 41), (1, 1)])
def test_any_image_size_keeps_shape_and_dtype(name, hw):
    image = np.random.default_rng(0).integers(0, 256, (*hw, 3), dtype=np.uint8)
    out = corrupt(image, name, 3, np.random.default_rng(1))
    assert out.shape == image.shape and out.dtype == np.uint8
    if min(hw) > 8:
        assert not np.array_equal(out, image)


@pytest.mark.parametrize("name", CORRUPTIONS)
def test_output_is_fixed_by_the_generator_and_global_state_is_untouched(name, images):
    np.random.seed(7)
    expected = np.random.random()
    np.random.seed(7)
    a = corrupt(images[0], name, 4, np.random.default_rng(5))
    b = corrupt(images[0], name, 4, np.random.default_rng(5))
    c = corrupt(images[0], name, 4, np.random.default_rng(6))
    assert np.random.random() == expected
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_higher_severity_changes_the_image_more(images):
    for name in CORRUPTIONS:
        change = [
            np.abs(corrupt(images[0], name, s, np.random.default_rng(0)).astype(float) - images[0]).mean()
            for s in (1, 5)
        ]
        assert change[1] > change[0], name


def test_invalid_name_severity_or_image_is_rejected_with_the_valid_values():
    image = np.zeros((40, 40, 3), np.uint8)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="snow, fog, frost"):
        corrupt(image, "rain", 1, rng)
    with pytest.raises(ValueError, match=r"\(1, 2, 3, 4, 5\)"):
        corrupt(image, "fog", 6, rng)
    with pytest.raises(ValueError, match=r"\(1, 2, 3, 4, 5\)"):
        corrupt(image, "fog", 0, rng)
    with pytest.raises(ValueError, match="uint8"):
        corrupt(image.astype(np.float32), "snow", 1, rng)
    with pytest.raises(ValueError, match="uint8"):
        corrupt(image[..., 0], "snow", 1, rng)


class _LegacyIntegers:
    """`Generator.integers` on top of a legacy `RandomState`, drawing what the reference draws."""

    def __init__(self, state: np.random.RandomState):
        self.state = state

    def integers(self, low, high=None):
        return self.state.randint(low, high)


@needs_reference
@pytest.mark.parametrize("name", CORRUPTIONS)
def test_same_random_numbers_give_the_reference_image(name, images):
    reference = _reference()
    textures = reference_frost_textures()
    for severity in SEVERITIES:
        state = np.random.RandomState(3)
        if name == "frost":
            ours = frost(images[1], severity, _LegacyIntegers(state), textures=textures)
        else:
            ours = corrupt(images[1], name, severity, state)
        np.random.seed(3)
        theirs = reference.corrupt(images[1], corruption_name=name, severity=severity)
        diff = np.abs(ours.astype(np.int16) - theirs)
        # Rounding only; snow's flakes may cross its threshold in a few pixels (bilinear weights).
        assert diff.mean() < 0.05 and (diff > 1).mean() < 1e-3, (name, severity, diff.mean(), diff.max())


def _mac(clean, corrupted) -> float:
    return float(np.abs(corrupted.astype(np.float32) - clean).mean())


def _ssim(clean, corrupted) -> float:
    from skimage.metrics import structural_similarity

    return float(structural_similarity(clean, corrupted, channel_axis=2, data_range=255))


def _difference(ours: list[float], theirs: list[float]) -> tuple[float, float]:
    """Mean difference of paired samples (same image, same frost texture) and its standard error."""
    d = np.asarray(ours) - np.asarray(theirs)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))


def _seed_picking(texture: int, textures: int = 5) -> int:
    """A seed of the global random state with which the reference's frost picks `texture`."""
    return next(s for s in range(1000) if np.random.RandomState(s).randint(textures) == texture)


def _draws(name: str, k: int, textures) -> list[tuple[int, list | None]]:
    """(seed, frost texture list or None) for the draws on image k."""
    if name == "frost":
        return [(_seed_picking(j), [textures[j]]) for j in range(len(textures))]
    return [(100 * k + d, None) for d in range(DRAWS[name])]


@needs_reference
@pytest.mark.parametrize("name", CORRUPTIONS)
def test_effect_matches_the_reference_within_tolerance(name, images):
    """MAC and SSIM per severity, ours (defaults) vs reference, averaged over scenes and draws.

    Frost is averaged over all five textures: texture j for ours, and the reference seeded so
    that it picks its texture j. SSIM varies little between draws and is computed on the first
    `SSIM_DRAWS` draws of each image only.
    """
    reference = _reference()
    textures = procedural_frost_textures()
    h, w = COMPARE_HW[name]
    sized = [cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) for image in images]
    for severity in SEVERITIES:
        mac_ours, mac_ref, ssim_ours, ssim_ref = [], [], [], []
        for k, image in enumerate(sized):
            for d, (seed, texture) in enumerate(_draws(name, k, textures)):
                rng = np.random.default_rng(seed)
                ours = (
                    frost(image, severity, rng, textures=texture)
                    if texture
                    else corrupt(image, name, severity, rng)
                )
                np.random.seed(seed)
                theirs = reference.corrupt(image, corruption_name=name, severity=severity)
                mac_ours.append(_mac(image, ours))
                mac_ref.append(_mac(image, theirs))
                if d < SSIM_DRAWS:
                    ssim_ours.append(_ssim(image, ours))
                    ssim_ref.append(_ssim(image, theirs))
        mac_diff, mac_se = _difference(mac_ours, mac_ref)
        ssim_diff, ssim_se = _difference(ssim_ours, ssim_ref)
        mac_tol = max(MAC_REL_TOL[name] * np.mean(mac_ref), SAMPLING_SE * mac_se)
        ssim_tol = max(SSIM_ABS_TOL[name], SAMPLING_SE * ssim_se)
        print(  # the table of docs/data.md (pytest -s)
            f"| {name} | {severity} | {w}x{h} | {len(mac_ours)} | {np.mean(mac_ours):.1f} | {np.mean(mac_ref):.1f} | "
            f"{mac_diff:+.1f} | {mac_tol:.1f} | {np.mean(ssim_ours):.3f} | {np.mean(ssim_ref):.3f} | "
            f"{ssim_diff:+.3f} | {ssim_tol:.3f} |"
        )
        assert abs(mac_diff) <= mac_tol, (name, severity, mac_diff, mac_tol)
        assert abs(ssim_diff) <= ssim_tol, (name, severity, ssim_diff, ssim_tol)


@needs_reference
def test_plasma_fractal_has_the_reference_distribution():
    reference = _reference()
    ours = np.array(
        [plasma_fractal(np.random.default_rng(s), 256, 1.7)[:150, :200].mean() for s in range(200)]
    )
    theirs = []
    for s in range(200):
        np.random.seed(s)
        theirs.append(reference.corruptions.plasma_fractal(256, 1.7)[:150, :200].mean())
    assert abs(ours.mean() - np.mean(theirs)) < 0.03 and abs(ours.std() - np.std(theirs)) < 0.03


@needs_reference
def test_procedural_frost_textures_match_the_reference_photographs_statistics():
    ours, theirs = procedural_frost_textures(), reference_frost_textures()
    assert len(ours) == len(theirs) == 5
    for a, b in zip(ours, theirs):
        assert a.shape == b.shape and a.dtype == np.uint8
        np.testing.assert_allclose(a.reshape(-1, 3).mean(0), b.reshape(-1, 3).mean(0), atol=1.0)
        np.testing.assert_allclose(a.reshape(-1, 3).std(0), b.reshape(-1, 3).std(0), atol=1.0)
        assert not a.flags.writeable


@needs_reference
def test_reference_textures_are_read_without_importing_the_package():
    code = (
        "import sys\n"
        "from skyseg_edge.data.frost_textures import reference_frost_textures\n"
        "assert len(reference_frost_textures()) == 5\n"
        "assert 'imagecorruptions' not in sys.modules\n"
        "from skyseg_edge.data import corrupt\n"
        "import numpy as np\n"
        "corrupt(np.zeros((64, 64, 3), np.uint8), 'frost', 2, np.random.default_rng(0))\n"
        "assert 'imagecorruptions' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
