"""A catalogue of bad inputs: each gets one exact line, no traceback, and loses nothing.

Every case runs the command line in-process (``ggpt.cli.main``) on a tiny scene (3 views stored at
128x96, run at width 64, the ``file`` prior) and checks the exit code, the exact line the user
reads, that an earlier run's output is still whole and that no temporary file is left behind.
``docs/bad-inputs.md`` is this table (``python tests/commands/test_bad_inputs.py`` prints it).
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "bad-inputs.md"
FAST = ["--quiet", "--width", "64", "--refine", "baseline"]
RUN = ["reconstruct", "{d}/scene", "--out", "{d}/out", "--prior", "file", *FAST]
EARLIER = "an earlier run's result"


@dataclass
class Case:
    """One bad input: what the user did, the command, and the exact line they get back."""

    name: str
    argv: list[str]
    rc: int
    line: str  # the line on stderr ("err"), stdout ("out") or in the log ("log"); {d}: the case's folder
    setup: Callable[[Path], None] = lambda d: None
    stream: str = "err"
    patch: tuple[str, Callable] | None = None  # (dotted attribute, replacement) while the command runs
    root_ok: bool = True  # False: the case needs a user that file permissions bind (not root)
    notes: list[str] = field(default_factory=list)


def tiny(d: Path) -> None:
    """The reconstruct tests' tiny scene in {d}/scene (``tests/reconstruct/conftest.py``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("tiny_scene", REPO / "tests" / "reconstruct" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.make_tiny_scene(d / "scene")


def photos(d: Path, arrays: list[np.ndarray], names: list[str] | None = None) -> None:
    from PIL import Image

    (d / "photos").mkdir(parents=True)
    for i, a in enumerate(arrays):
        Image.fromarray(a).save(d / "photos" / f"{names[i] if names else i}.png")


def noise(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (96, 128, 3), dtype=np.uint8)


def halves(d: Path) -> None:
    """The left half of a sample photo and the right half mirrored: no point is seen in both."""
    from PIL import Image

    from ggpt.commands.demo import sample_dir

    a = np.asarray(Image.open(sample_dir() / "images" / "000000.jpg").convert("RGB").resize((256, 96)))
    photos(d, [a[:, :128].copy(), a[:, 128:][:, ::-1].copy()], ["a", "b"])


def edit_prior(d: Path, **changes) -> None:
    """Rewrite the scene's prior.npz with some arrays changed."""
    path = d / "scene" / "prior.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(path, **arrays)


def registered(flags: list[bool]) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        tiny(d)
        edit_prior(d, registered=np.array(flags))

    return setup


def nan_conf(d: Path) -> None:
    tiny(d)
    with np.load(d / "scene" / "prior.npz") as z:
        conf = z["conf"].copy()
    conf[1, :2, :6] = np.nan
    edit_prior(d, conf=conf)


def cut_prior(d: Path) -> None:
    tiny(d)
    data = (d / "scene" / "prior.npz").read_bytes()
    (d / "scene" / "prior.npz").write_bytes(data[: len(data) // 2])


def garbage_prior(d: Path) -> None:
    tiny(d)
    (d / "scene" / "prior.npz").write_bytes(np.random.default_rng(0).bytes(5000))


def with_file(name: str, data) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        tiny(d)
        if isinstance(data, np.ndarray):
            np.save(d / name, data)
        else:
            (d / name).write_text(data)

    return setup


def bent_poses(d: Path) -> None:
    tiny(d)
    E = np.load(d / "scene" / "extrinsics.npy")
    E[1, :3, :3] *= 2.0
    np.save(d / "poses.npy", E)


def cameras_only(d: Path) -> None:
    tiny(d)
    shutil.rmtree(d / "scene" / "depths")


def no_ground_truth(d: Path) -> None:
    tiny(d)
    (d / "scene" / "extrinsics.npy").unlink()


def read_only(d: Path) -> None:
    tiny(d)
    (d / "locked").mkdir()
    (d / "locked").chmod(0o555)


def refuse_writes(src, dst, *args, **kwargs):
    """``os.replace`` on a disk that refuses every write (a read-only mount, a full disk)."""
    raise PermissionError(errno.EACCES, "Permission denied", str(dst))


def truncated_image(d: Path) -> None:
    photos(d, [noise(0), noise(1)])
    data = (d / "photos" / "1.png").read_bytes()
    (d / "photos" / "1.png").write_bytes(data[:300])


CASES = [
    Case("a folder of unrelated images (noise), the default colmap prior",
         ["reconstruct", "{d}/photos", "--out", "{d}/out", *FAST[:1], "--width", "128", "--refine", "baseline"], 1,
         "ggpt reconstruct: error: prior 'colmap' on the scene: COLMAP registered 0 of 3 views (needs at least 2); it "
         "could not place 0, 1, 2. The images may overlap too little or lack texture; try a learned prior backend "
         "(--prior vggt, pi3, mapanything or da3)",
         lambda d: photos(d, [noise(i) for i in range(3)])),
    Case("a folder of unrelated images (noise) with a learned prior (prior.npz)",
         ["reconstruct", "{d}/photos", "--out", "{d}/out", "--prior", "file", "--prior-file", "{d}/prior.npz", *FAST],
         0, "grounding linked 0 pixels to X_s (the views share no trusted matches): the result is the prior as it is, "
         "on its own cameras",
         lambda d: (tiny(d / "t"), photos(d, [noise(i) for i in range(3)]),
                    shutil.copy(d / "t" / "scene" / "prior.npz", d / "prior.npz")), stream="log"),
    Case("a folder of all-black images", ["reconstruct", "{d}/photos", "--out", "{d}/out", *FAST], 1,
         "ggpt reconstruct: error: image {d}/photos/0.png: every pixel is about the same colour (RGB (0, 0, 0)); "
         "nothing in it can be matched or placed: remove it",
         lambda d: photos(d, [np.zeros((96, 128, 3), np.uint8)] * 3)),
    Case("two images with no overlap",
         ["reconstruct", "{d}/photos", "--out", "{d}/out", *FAST[:1], "--width", "128", "--refine", "baseline"], 1,
         "ggpt reconstruct: error: prior 'colmap' on the scene: COLMAP registered 0 of 2 views (needs at least 2); it "
         "could not place a, b. The images may overlap too little or lack texture; try a learned prior backend "
         "(--prior vggt, pi3, mapanything or da3)", halves),
    Case("a view the prior cannot place (prior.npz `registered` False)", RUN, 0,
         "the prior could not place 1 of 3 views; left out of the reconstruction: 000001",
         registered([True, False, True]), stream="log"),
    Case("only one view the prior can place", RUN, 1,
         "ggpt reconstruct: error: --prior file: the prior placed 1 of 3 views (not placed: 000000, 000002); a "
         "reconstruction needs at least 2 placed views (give --poses, or photos that overlap more)",
         registered([False, True, False])),
    Case("`--max-views 1`", [*RUN, "--max-views", "1"], 1,
         "ggpt reconstruct: error: --max-views 1: a reconstruction needs at least 2 views", tiny),
    Case("intrinsics of the wrong shape (4x4)", [*RUN, "--intrinsics", "{d}/K.npy"], 1,
         "ggpt reconstruct: error: intrinsics file {d}/K.npy: shape (4, 4) (16 numbers); expected (3, 3) for all "
         "views or (3, 3, 3) / (3, 9), one per image (3 images)", with_file("K.npy", np.eye(4))),
    Case("poses that are not rigid (a rotation scaled by 2)", [*RUN, "--poses", "{d}/poses.npy"], 1,
         "ggpt reconstruct: error: poses file {d}/poses.npy: matrix 1 (of 1 bad) has no rotation in its top-left "
         "3x3 (expected orthonormal with determinant +1, world-to-camera)", bent_poses),
    Case("a truncated prior.npz", RUN, 1,
         "ggpt reconstruct: error: prior {d}/scene/prior.npz: not a readable .npz file (not a whole zip archive: "
         "truncated, corrupt or another format)", cut_prior),
    Case("a corrupt prior.npz (random bytes)", RUN, 1,
         "ggpt reconstruct: error: prior {d}/scene/prior.npz: not a readable .npz file (not a whole zip archive: "
         "truncated, corrupt or another format)", garbage_prior),
    Case("a prior with NaNs only in its confidence", RUN, 1,
         "ggpt reconstruct: error: conf in prior {d}/scene/prior.npz: 12 non-finite values (NaN or inf); expected "
         "all finite", nan_conf),
    Case("`--out` naming an existing file", [*RUN[:3], "{d}/out.txt", *RUN[4:]], 1,
         "ggpt reconstruct: error: --out {d}/out.txt: is a file; expected a folder (new or from an earlier run)",
         with_file("out.txt", EARLIER)),
    Case("`--out` under a file", [*RUN[:3], "{d}/out.txt/run", *RUN[4:]], 1,
         "ggpt reconstruct: error: --out {d}/out.txt/run: {d}/out.txt is a file, so no folder can be made under it",
         with_file("out.txt", EARLIER)),
    Case("a read-only output folder (permissions)", [*RUN[:3], "{d}/locked/out", *RUN[4:]], 1,
         "ggpt reconstruct: error: --out {d}/locked/out: {d}/locked is not writable", read_only, root_ok=False),
    Case("an output folder the disk refuses to write (read-only mount, full disk)", RUN, 1,
         "ggpt reconstruct: error: {d}/out/cache/prior.npz: Permission denied", tiny,
         patch=("os.replace", refuse_writes)),
    Case("a video that does not decode", ["reconstruct", "{d}/clip.mp4", "--out", "{d}/out", *FAST], 1,
         "ggpt reconstruct: error: video {d}/clip.mp4: OpenCV cannot open it; expected a readable video file",
         lambda d: (d / "clip.mp4").write_bytes(b"not a video " * 200)),
    Case("an image that does not decode (truncated PNG)", ["reconstruct", "{d}/photos", "--out", "{d}/out", *FAST], 1,
         "ggpt reconstruct: error: image {d}/photos/1.png: cannot be decoded (image file is truncated); expected a "
         "readable JPEG/PNG/TIFF file", truncated_image),
    Case("an input folder that does not exist", ["reconstruct", "{d}/nothing", "--out", "{d}/out", *FAST], 1,
         "ggpt reconstruct: error: input {d}/nothing does not exist; expected a folder of images, a scene folder or "
         "a video file"),
    Case("a folder with one image", ["reconstruct", "{d}/photos", "--out", "{d}/out", *FAST], 1,
         "ggpt reconstruct: error: input folder {d}/photos: only one image (0.png); a reconstruction needs at least "
         "2 views of the scene", lambda d: photos(d, [noise(0)])),
    Case("`--width 16`", [*RUN, "--width", "16"], 1,
         "ggpt reconstruct: error: --width 16: expected at least 32 pixels", tiny),
    Case("`ggpt eval` of a prediction file that does not exist", ["eval", "{d}/missing.npz", "{d}/scene"], 1,
         "ggpt eval: error: prediction {d}/missing.npz does not exist", tiny),
    Case("`ggpt eval` on a scene without ground truth", ["eval", "{d}/scene/prior.npz", "{d}/scene"], 1,
         "ggpt eval: error: scene {d}/scene: no ground truth (extrinsics.npy, intrinsics.npy) to evaluate against",
         no_ground_truth),
    Case("`ggpt eval` on a scene with cameras but no depth", ["eval", "{d}/scene/prior.npz", "{d}/scene"], 0,
         "no ground-truth depth in {d}/scene: point and depth metrics n/a", cameras_only, stream="out"),
]

STAGE_PATCHES = {  # a function each stage calls, to raise Ctrl-C inside it
    "prior": "ggpt.reconstruct.api.run_prior",
    "grounding": "ggpt.pipeline.ground",
    "refinement (baseline)": "ggpt.refine.api.refine",
    "outputs": "ggpt.reconstruct.outputs.write_depths",  # after the clouds are written, before the maps
}
INTERRUPT = ("ggpt reconstruct: interrupted during the {stage} stage; finished stages are kept in {d}/out/cache: run "
             "the same command with --resume to go on")
RESUMED = {"prior": "prior, grounding", "grounding": "prior, grounding", "refinement (baseline)": "prior, grounding",
           "outputs": "prior, grounding, refinement"}


def run(argv: list[str], d: Path, capsys, caplog) -> tuple[int, str, str, str]:
    from ggpt.cli import main

    caplog.clear()
    capsys.readouterr()
    rc = main([a.format(d=d) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.err, cap.out, caplog.text


def line_in(text: str, line: str) -> bool:
    return line in text.splitlines() or any(x.endswith(line) for x in text.splitlines())


def earlier_run(d: Path, capsys, caplog) -> dict[str, bytes]:
    """An earlier run's outputs in {d}/out (refiner "prior"), as name -> bytes of its clouds and cameras."""
    assert run([*RUN[:-1], "prior"], d, capsys, caplog)[0] == 0
    return {p: (d / "out" / p).read_bytes() for p in ("ggpt_points.ply", "cameras.json", "sfm_points.ply")}


def leftovers(folder: Path) -> list[Path]:
    """Temporary files or folders of atomic writes (``.NAME.tmp-*``, ``.NAME.old-*``)."""
    return [p for p in folder.rglob(".*") if ".tmp-" in p.name or ".old-" in p.name] if folder.exists() else []


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_gets_its_line_and_loses_nothing(case, tmp_path, capsys, caplog, monkeypatch):
    if not case.root_ok and os.geteuid() == 0:
        pytest.skip("root writes through any permission; the disk-refusal case covers the message path")
    d = tmp_path
    case.setup(d)
    out = d / "out"
    if "{d}/out" in case.argv:
        out.mkdir(exist_ok=True)
        (out / "ggpt_points.ply").write_text(EARLIER)
    if case.patch:
        monkeypatch.setattr(case.patch[0], case.patch[1])
    rc, err, stdout, log = run(case.argv, d, capsys, caplog)
    if case.patch:
        monkeypatch.undo()
    text = {"err": err, "out": stdout, "log": log}[case.stream]
    assert rc == case.rc, err
    assert line_in(text, case.line.format(d=d)), text
    assert "Traceback" not in err
    if case.rc:
        assert err.strip().splitlines()[-1] == case.line.format(d=d)
        if (out / "ggpt_points.ply").exists():
            assert (out / "ggpt_points.ply").read_text() == EARLIER
        if (d / "out.txt").exists():
            assert (d / "out.txt").read_text() == EARLIER
    else:
        from ggpt.io.ply import read_ply

        if case.argv[0] == "reconstruct":
            assert len(read_ply(out / "ggpt_points.ply")["x"]) > 0
    assert leftovers(d) == []


@pytest.mark.parametrize("stage", list(STAGE_PATCHES))
def test_ctrl_c_in_each_stage_then_resume(stage, tmp_path, capsys, caplog, monkeypatch):
    d = tmp_path
    tiny(d)
    before = earlier_run(d, capsys, caplog)

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(STAGE_PATCHES[stage], interrupt)
    rc, err, _, _ = run(RUN, d, capsys, caplog)
    monkeypatch.undo()
    assert rc == 130 and err.strip().splitlines()[-1] == INTERRUPT.format(stage=stage, d=d)
    assert leftovers(d) == []
    if stage != "outputs":  # nothing of the earlier run is touched before the outputs stage
        assert {p: (d / "out" / p).read_bytes() for p in before} == before
    rc, err, stdout, _ = run([*RUN, "--resume"], d, capsys, caplog)
    assert rc == 0 and f"from the cache: {RESUMED[stage]}" in stdout.splitlines()
    from ggpt.io.ply import read_ply

    assert len(read_ply(d / "out" / "ggpt_points.ply")["x"]) == 3 * 48 * 64 and leftovers(d) == []


def test_a_changed_option_under_resume_runs_that_stage_and_the_later_ones_again(tmp_path, capsys, caplog):
    d = tmp_path
    tiny(d)
    earlier_run(d, capsys, caplog)  # --refine prior
    rc, _, stdout, _ = run([*RUN, "--resume"], d, capsys, caplog)  # --refine baseline
    assert rc == 0 and "from the cache: prior, grounding" in stdout.splitlines()
    assert "refiner baseline" in stdout
    rc, _, stdout, _ = run([*RUN, "--resume", "--width", "96"], d, capsys, caplog)  # every stage depends on it
    assert rc == 0 and not any(x.startswith("from the cache") for x in stdout.splitlines())


EXTRA_ROWS = [(f"Ctrl-C in the {stage} stage (over an earlier `--refine prior` run), then the same command with "
               "`--resume`", "130, then 0",
               f"`{INTERRUPT.format(stage=stage, d='DIR')}`; then stdout: `from the cache: {RESUMED[stage]}`")
              for stage in STAGE_PATCHES] + [
    ("a changed option under `--resume` (`--refine prior`, then `--refine baseline --resume`)", "0",
     "stdout: `from the cache: prior, grounding` (the refinement and the outputs run again)")]


def catalogue_markdown() -> str:
    """docs/bad-inputs.md: every case of this file as a table."""
    lines = ["# Bad inputs: what each gets", "",
             "Each row is a test in `tests/commands/test_bad_inputs.py` (the command run in-process on a tiny",
             "scene; `DIR` is the case's folder). Exit 1: ggpt cannot go on and says why in one line on stderr,",
             "writes nothing half-way and keeps an earlier run's outputs. Exit 0: a documented safe fallback, named",
             "in a warning (log) or on stdout. Exit 130: interrupted; finished stages stay in `DIR/out/cache`.", "",
             "| input | exit code | message |", "|---|---|---|"]
    for c in CASES:
        where = {"err": "", "out": "stdout: ", "log": "warning: "}[c.stream]
        lines.append(f"| {c.name} | {c.rc} | {where}`{c.line.format(d='DIR')}` |")
    lines += [f"| {name} | {rc} | {msg} |" for name, rc, msg in EXTRA_ROWS]
    return "\n".join(lines) + "\n"


def test_docs_table_is_this_catalogue():
    assert len(CASES) + len(EXTRA_ROWS) >= 20
    assert DOC.read_text() == catalogue_markdown(), f"regenerate: python {Path(__file__).relative_to(REPO)} > {DOC}"


if __name__ == "__main__":
    sys.stdout.write(catalogue_markdown())
