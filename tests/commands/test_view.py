"""``ggpt view DIR``: a headless viser server on a free port serves the page and holds the scene's nodes."""

import socket
import urllib.request

import pytest

viser = pytest.importorskip("viser")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_serves_the_clouds_and_camera_frusta(tmp_path):
    import ggpt
    from ggpt.commands.view import serve

    from tests.reconstruct.conftest import make_tiny_scene  # noqa: I001  (the reconstruct tests' scene)

    scene = make_tiny_scene(tmp_path / "scene")
    ggpt.reconstruct(scene, tmp_path / "out", prior="file", width=64, refine="prior", report=False, progress=False)
    port = _free_port()
    server, nodes = serve(tmp_path / "out", port=port)
    try:
        assert server.get_port() == port
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        assert {"/prior", "/sfm", "/refined"} <= set(nodes)
        assert sorted(k for k in nodes if k.startswith("/cameras/")) == ["/cameras/000000", "/cameras/000001",
                                                                          "/cameras/000002"]
        assert nodes["/refined"].visible and not nodes["/prior"].visible  # toggles start on the refinement
        assert nodes["/cameras/000001"].image is not None
    finally:
        server.stop()


def test_view_of_a_folder_without_a_reconstruction_fails_clearly(tmp_path, capsys):
    from ggpt.cli import main

    assert main(["view", str(tmp_path)]) == 1
    assert "no cameras.json" in capsys.readouterr().err
