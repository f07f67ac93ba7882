import numpy as np
import pytest

from libeamsnet.config import build
from libeamsnet.errors import ConfigError
from libeamsnet.physics.beams import (
    PRESETS,
    SynthesizeConfig,
    beam_matrix,
    least_squares,
    noise_covariance,
    synthesize_beams,
)


def test_beam_geometry_janus_x():
    H = beam_matrix(20.0)
    assert H.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(H, axis=1), 1.0, atol=1e-12)
    # beam i at azimuth 45 + (i-1) 90 deg: horizontal parts point to the four diagonals
    az = np.rad2deg(np.arctan2(H[:, 1], H[:, 0])) % 360
    np.testing.assert_allclose(az, [45, 135, 225, 315], atol=1e-9)
    np.testing.assert_allclose(H[:, 2], np.cos(np.deg2rad(20)), atol=1e-12)


def test_ls_on_error_free_beams_returns_v():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(1000, 3)) * [1.5, 0.5, 0.2]
    H = beam_matrix(20.0)
    np.testing.assert_allclose(least_squares(H, v @ H.T), v, atol=1e-9)
    # any three beams also determine v exactly
    for drop in range(4):
        keep = [i for i in range(4) if i != drop]
        np.testing.assert_allclose(least_squares(H[keep], (v @ H.T)[:, keep]), v, atol=1e-9)


def test_error_model_statistics_recovered_from_large_sample():
    cfg = SynthesizeConfig(scale_factor=0.03, bias=0.02, noise_std=0.042)
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200_000, 3)) * [1.5, 0.6, 0.3] + [1.2, 0.0, 0.0]
    ref, meas = synthesize_beams(v, cfg, np.random.default_rng(2))
    np.testing.assert_allclose(ref, v @ beam_matrix(20.0).T, atol=1e-12)
    for i in range(4):
        # meas_i = (1 + s) ref_i + b + n: a straight-line fit recovers s and b, its residual n
        slope, intercept = np.polyfit(ref[:, i], meas[:, i], 1)
        resid = meas[:, i] - (slope * ref[:, i] + intercept)
        assert slope - 1 == pytest.approx(0.03, abs=1e-3)
        assert intercept == pytest.approx(0.02, abs=1e-3)
        assert resid.std() == pytest.approx(0.042, rel=0.01)
        assert abs(resid.mean()) < 1e-3


def test_noise_is_seeded_and_independent_per_beam():
    cfg = SynthesizeConfig()
    v = np.ones((50_000, 3))
    _, a = synthesize_beams(v, cfg, np.random.default_rng(5))
    _, b = synthesize_beams(v, cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    corr = np.corrcoef((a - a.mean(0)).T)
    assert np.abs(corr[np.triu_indices(4, 1)]).max() < 0.02


def test_presets_and_values():
    assert SynthesizeConfig().values() == {"scale_factor": 0.007, "bias": 0.0001, "noise_std": 0.042}
    code = SynthesizeConfig(preset="beamsnet-code").values()
    assert code["noise_std"] == pytest.approx(0.042**2) and code["bias"] == 0.001
    assert PRESETS["paper"] == SynthesizeConfig().values()
    np.testing.assert_allclose(noise_covariance(SynthesizeConfig(), [0, 2]), np.eye(2) * 0.042**2)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"tilt_deg": 95}, "tilt_deg"),
        ({"noise_std": -1}, "noise_std"),
        ({"preset": "magic"}, "preset"),
        ({"noise": 0.1}, "noise"),
        ({"seed": "one"}, "seed"),
    ],
)
def test_bad_config_names_file_and_field(data, field):
    with pytest.raises(ConfigError) as e:
        build(SynthesizeConfig, data, "params.yaml [synthesize]")
    assert "params.yaml [synthesize]" in str(e.value) and field in str(e.value)


def test_synthesize_writes_no_split_when_one_is_bad(tmp_path):
    """A corrupt test split must not leave new train/val beams beside the old test ones."""
    from libeamsnet.cli import synthesize
    from libeamsnet.data.rawdata import from_beamsnet_arrays, save_split
    from libeamsnet.errors import DataError

    rng = np.random.default_rng(0)
    raw, out = tmp_path / "raw", tmp_path / "beams"
    for name in ("train", "val"):
        split = from_beamsnet_arrays(rng.normal(0, 0.1, (3, 500, 2)), rng.normal(1, 0.1, (3, 5)))
        save_split(raw / f"{name}.npz", split)
    (raw / "test.npz").write_bytes(b"not an npz")
    (tmp_path / "params.yaml").write_text("synthesize: {}\n")
    with pytest.raises(DataError, match="test.npz"):
        synthesize.main(["--params", str(tmp_path / "params.yaml"), "--raw", str(raw), "--out", str(out)])
    assert not out.exists() or list(out.iterdir()) == []
    save_split(raw / "test.npz", from_beamsnet_arrays(rng.normal(0, 0.1, (3, 500, 2)), rng.normal(1, 0.1, (3, 5))))
    synthesize.main(["--params", str(tmp_path / "params.yaml"), "--raw", str(raw), "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == ["error_model.json", "test.npz", "train.npz", "val.npz"]


def test_the_beams_tilt_and_error_model_travel_to_the_windows_and_are_checked(tmp_path):
    """synthesize records tilt and error model, the window stage copies them into norm.json, and a later
    stage computing with another synthesize section (tilt 25 on beams made at 20) gets a DataError instead
    of LS / MMSE numbers from the wrong geometry."""
    import json

    from libeamsnet.cli import synthesize, window
    from libeamsnet.data.rawdata import from_beamsnet_arrays, save_split
    from libeamsnet.data.windows import beam_error_model
    from libeamsnet.errors import DataError
    from libeamsnet.physics.beams import SynthesizeConfig, check_error_model, error_model

    rng = np.random.default_rng(0)
    raw, beams, wins = tmp_path / "raw", tmp_path / "beams", tmp_path / "windows"
    for name in ("train", "val", "test"):
        save_split(
            raw / f"{name}.npz", from_beamsnet_arrays(rng.normal(0, 0.1, (3, 500, 2)), rng.normal(1, 0.1, (3, 5)))
        )
    params = tmp_path / "params.yaml"
    params.write_text("synthesize:\n  tilt_deg: 20.0\n  preset: beamsnet-code\n")
    synthesize.main(["--params", str(params), "--raw", str(raw), "--out", str(beams)])
    window.main(
        [
            "--params",
            str(params),
            "--raw",
            str(raw),
            "--beams",
            str(beams),
            "--out",
            str(wins),
            "--summary",
            str(tmp_path / "s.json"),
        ]
    )
    made = SynthesizeConfig(tilt_deg=20.0, preset="beamsnet-code")
    assert beam_error_model(beams) == beam_error_model(wins) == error_model(made)
    assert json.loads((wins / "norm.json").read_text())["beam_error_model"]["tilt_deg"] == 20.0
    check_error_model(beam_error_model(wins), made, "w")  # the same section: no error
    check_error_model(None, SynthesizeConfig(tilt_deg=25.0), "w")  # data from before the record: not checked
    with pytest.raises(
        DataError, match=r"norm.json: tilt_deg: the beams were synthesized with tilt_deg = 20.0, .* says 25.0"
    ):
        check_error_model(
            beam_error_model(wins), SynthesizeConfig(tilt_deg=25.0, preset="beamsnet-code"), str(wins / "norm.json")
        )
    with pytest.raises(DataError, match=r"bias: the beams were synthesized with bias = 0.001,"):
        check_error_model(beam_error_model(beams), SynthesizeConfig(tilt_deg=20.0), "b")  # preset none: another bias
