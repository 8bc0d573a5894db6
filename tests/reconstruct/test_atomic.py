import pytest

from ggpt.reconstruct.atomic import atomic_dir, atomic_path, write_text


def test_atomic_path_keeps_the_old_file_when_writing_fails(tmp_path):
    target = write_text(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temporary left behind
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".txt" and tmp != target
        tmp.write_text("new")
    assert target.read_text() == "new"


def test_atomic_dir_replaces_the_whole_folder_or_nothing(tmp_path):
    with atomic_dir(tmp_path / "d") as d:
        (d / "one").write_text("1")
        (d / "two").write_text("2")
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "d") as d:
            (d / "three").write_text("3")
            raise RuntimeError("killed")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["one", "two"]
    with atomic_dir(tmp_path / "d") as d:
        (d / "three").write_text("3")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["three"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]
