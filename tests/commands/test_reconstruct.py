"""``ggpt reconstruct`` from the command line: a user's mistake gets one line, no traceback, nothing written."""

import numpy as np
import pytest
from PIL import Image

from ggpt.cli import main


def _photos(folder, n=2):
    folder.mkdir(parents=True)
    for i in range(n):
        Image.fromarray(np.random.default_rng(i).integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(folder / f"{i}.png")
    return folder


@pytest.mark.parametrize("case, expected", [
    ("empty", "no images found"),
    ("one", "only one image"),
    ("identical", "are identical"),
    ("truncated", "cannot be decoded"),
    ("ggpt", "--refine ggpt needs GGPT weights"),
    ("intrinsics", "expected (3, 3) for all views"),
    ("poses", "expected (2, 4, 4) or (2, 3, 4)"),
    ("unknown_prior", "unknown backend"),
])
def test_bad_input_gets_a_clear_error_and_nothing_is_written(tmp_path, capsys, monkeypatch, case, expected):
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint", lambda *args, **kwargs: None)  # a version without weights
    monkeypatch.setattr("ggpt.weights.shipped_checkpoint_for", lambda *args, **kwargs: None)
    photos = tmp_path / "photos"
    args = ["--prior", "file"]
    if case == "empty":
        photos.mkdir()
    elif case == "one":
        _photos(photos, 1)
    else:
        _photos(photos, 2)
    if case == "identical":
        (photos / "2.png").write_bytes((photos / "0.png").read_bytes())
    if case == "truncated":
        data = (photos / "1.png").read_bytes()
        (photos / "1.png").write_bytes(data[:200])
    if case == "ggpt":
        args += ["--refine", "ggpt"]
    if case == "intrinsics":
        np.save(tmp_path / "K.npy", np.eye(4))
        args += ["--intrinsics", str(tmp_path / "K.npy")]
    if case == "poses":
        np.savetxt(tmp_path / "poses.txt", np.eye(4))
        args += ["--poses", str(tmp_path / "poses.txt")]
    if case == "unknown_prior":
        args = ["--prior", "nosuchmodel"]
    out = tmp_path / "out"
    (tmp_path / "keep").mkdir()
    assert main(["reconstruct", str(photos), "--out", str(out), "--quiet", *args]) == 1
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not out.exists()


def test_a_failed_run_keeps_the_outputs_of_an_earlier_one(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "ggpt_points.ply").write_text("earlier result")
    photos = _photos(tmp_path / "photos", 2)
    (photos / "3.png").write_bytes((photos / "0.png").read_bytes())
    assert main(["reconstruct", str(photos), "--out", str(out), "--prior", "file", "--quiet"]) == 1
    assert (out / "ggpt_points.ply").read_text() == "earlier result"


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit):
        main(["reconstruct", "--help"])
    text = capsys.readouterr().out
    for option in ("--prior", "--refine", "--intrinsics", "--poses", "--max-views", "--device", "--resume", "--frames"):
        assert option in text
