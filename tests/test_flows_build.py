"""The build flow under Prefect gives the same rows as the plain function."""

from peduncle import build as B
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.storage import Storage

COLUMNS = [
    "recording",
    "stamp_ns",
    "pepper_index",
    "roi_box",
    "box3d_centre",
    "split",
    "colour_crop",
]


def test_build_flow_matches_plain_build(sim_trip, tmp_path, prefect_harness):
    from peduncle_flows.build import build_flow

    stores = []
    for name in ("flow", "plain"):
        s = Storage(tmp_path / name)
        ingest_paths(
            [sim_trip / "recordings"], s, IngestOptions(annotations=str(sim_trip / "annotations"))
        )
        stores.append(s)
    result = build_flow(storage=str(stores[0].root), fruit_labels=str(sim_trip / "ground_truth"))
    B.build(stores[1], fruit_labels=sim_trip / "ground_truth")
    assert result["parts_built"] == 1 and result["frames"] == 3 and not result["errors"]
    a, b = (
        s.read("rois", columns=COLUMNS).sort_by(
            [("stamp_ns", "ascending"), ("pepper_index", "ascending")]
        )
        for s in stores
    )
    assert a.equals(b)
    pa_, pb_ = (
        s.read("points", columns=["stamp_ns", "pepper_index", "xyz", "fpfh"]).sort_by(
            [("stamp_ns", "ascending"), ("pepper_index", "ascending")]
        )
        for s in stores
    )
    assert pa_.equals(pb_)
    again = build_flow(storage=str(stores[0].root))
    assert again["parts_built"] == 0 and again["parts_up_to_date"] == 1
