"""An --annotations folder laid out otherwise than ingest reads it is said (sweep 11, 1a)."""

from __future__ import annotations

import json
import shutil

from peduncle.cli import main
from peduncle.ingest.annotation_folders import unread_annotations


def _ingest(capsys, *args: str) -> tuple[int, dict, str]:
    rc = main(["--json", "ingest", *args])
    out = capsys.readouterr()
    return rc, json.loads(out.out), " ".join(out.err.split())


def test_an_annotations_folder_one_level_off_or_empty_is_said(sim_trip, tmp_path, capsys):
    """`ingest trip/recordings --annotations trip` (the trip folder, not its annotations/), one
    level too deep (`an/x/<recording>/<stamp>.png`) or an empty folder once gave "0 labelled",
    exit 0, without a word: the check for folders matching no recording only looked at folders
    holding masks themselves."""
    trip = shutil.copytree(sim_trip, tmp_path / "trip")
    [rec] = (trip / "recordings").glob("*.mcap")
    deep = tmp_path / "an"
    shutil.copytree(trip / "annotations", deep / "x")
    (tmp_path / "empty").mkdir()
    cases = [
        (trip, "holds no masks where they are read", trip / "annotations"),
        (deep, "holds no masks where they are read", deep / "x"),
        (tmp_path / "empty", "it is empty", None),
    ]
    for n, (folder, held, better) in enumerate(cases):
        st = str(tmp_path / f"st{n}")
        rc, said, err = _ingest(
            capsys, str(trip / "recordings"), "--annotations", str(folder), "--storage", st
        )
        assert said["recordings"][0]["labelled"] == 0
        unread = said["annotations_unread"]
        assert unread.startswith(f"--annotations {folder}: no masks for any recording"), unread
        # sweep 15, W6: "their frames are unlabelled" beside "3 labelled (3 kept)"
        assert "keep the labels already stored" in unread and "unlabelled" not in unread
        assert held in unread and f"{folder}/<recording stem>/<stamp_ns>.png" in unread
        assert (f"{better} looks like the annotations folder" in unread) == (better is not None)
        assert unread in err
    # the folder laid out right: labelled, nothing said
    rc, said, err = _ingest(
        capsys,
        str(rec),
        "--annotations",
        str(trip / "annotations"),
        "--storage",
        str(tmp_path / "ok"),
    )
    assert rc == 0 and said["recordings"][0]["labelled"] == 3 and said["annotations_unread"] is None
    # masks under another recording's name only: said, naming them (the stray folders too)
    other = tmp_path / "other"
    shutil.copytree(trip / "annotations" / rec.stem, other / "someone_else_r00")
    text = unread_annotations(other, [rec.stem])
    assert "1 folder(s) of masks (someone_else_r00) are named after none" in text
    assert rec.stem in text
    assert unread_annotations(other, []) is None  # nothing ingested: nothing to label
