"""The detector registry: kinds, display names, artefact names, and the light import."""

import subprocess
import sys

import pytest

from peduncle import detectors
from peduncle.detectors import ModelName


def test_kinds_and_defaults():
    assert detectors.kinds() == ("miniinception", "pfh-svm", "colour-only")
    assert detectors.default_kinds() == ("miniinception", "pfh-svm")  # the study's two
    assert detectors.get("pfh-svm").needs_depth and not detectors.get("colour-only").needs_depth
    assert detectors.display_name("miniinception") == "MiniInception"
    assert detectors.display_name("retired-kind") == "retired-kind"  # an old artefact's
    with pytest.raises(ValueError, match="unknown detector 'svm'.*known: miniinception"):
        detectors.get("svm")
    with pytest.raises(ValueError, match="registered twice"):
        detectors.register(detectors.get("pfh-svm"))


@pytest.mark.parametrize(
    ("name", "parsed"),
    [
        ("miniinception-all", ModelName("miniinception")),
        ("miniinception-all-41f", ModelName("miniinception", "all", 41)),
        ("pfh-svm-ducati", ModelName("pfh-svm", "ducati")),
        ("colour-only-california-wonder-74f", ModelName("colour-only", "california-wonder", 74)),
        ("colour-only-x-0f", ModelName("colour-only", "x-0f")),  # 0 frames: part of the name
    ],
)
def test_model_names_round_trip(name, parsed):
    assert ModelName.parse(name) == parsed
    assert str(parsed) == name


@pytest.mark.parametrize("name", ["pepper-hsv", "miniinception", "miniinception-", "svm-all"])
def test_names_of_no_detector_are_refused(name):
    with pytest.raises(ValueError):
        ModelName.parse(name)


def test_refs():
    assert detectors.parse_ref("pfh-svm-all") == ("pfh-svm-all", None)
    assert detectors.parse_ref("pfh-svm-all@v1") == ("pfh-svm-all", "v1")
    for bad in ("", "@v1", "pfh-svm-all@"):
        with pytest.raises(ValueError):
            detectors.parse_ref(bad)


def test_the_registry_imports_no_torch_and_no_open3d():
    code = (
        "import sys, peduncle.detectors, peduncle.report;"
        "print(sorted(m for m in ('torch', 'open3d', 'sklearn') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_missing_version_is_named_with_the_stored_ones(tmp_path):
    """Before: 'no model X' although `peduncle models` listed two versions of it."""
    from peduncle.storage import Storage

    storage = Storage(tmp_path)
    folder = tmp_path / "models" / "colour-only-all"
    (folder / "v1").mkdir(parents=True)
    (folder / "v1" / "manifest.json").write_text('{"name": "colour-only-all", "version": "v1"}')
    (folder / "LATEST").write_text("v0000000000ff")  # a hand edit, or a lost version folder
    with pytest.raises(LookupError, match="LATEST names 'v0000000000ff'.*stored versions: v1"):
        detectors.resolve_ref(storage, "colour-only-all")
    with pytest.raises(LookupError, match="version v9 is not stored.*v1"):
        detectors.resolve_ref(storage, "colour-only-all@v9")
    assert detectors.resolve_ref(storage, "colour-only-all@v1").endswith("v1")
    with pytest.raises(LookupError, match="no model nosuch-all"):
        detectors.resolve_ref(storage, "nosuch-all")
