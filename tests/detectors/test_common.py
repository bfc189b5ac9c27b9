"""What every stored detector shares: its config saved beside the weights, read back as trained."""

import json

from peduncle.config import PipelineConfig
from peduncle.detectors.common import load_config, save_config


def test_a_model_saved_before_a_config_field_was_renamed_still_loads(tmp_path):
    save_config(tmp_path, PipelineConfig.load(None, ["ingest.pair_tolerance_ms=30"]))
    data = json.loads((tmp_path / "config.json").read_text())
    assert load_config(tmp_path).ingest.pair_tolerance_ms == 30.0
    # as models trained before pair_tolerance_ns became pair_tolerance_ms wrote it
    data["ingest"]["pair_tolerance_ns"] = 25_000_000
    del data["ingest"]["pair_tolerance_ms"]
    (tmp_path / "config.json").write_text(json.dumps(data))
    cfg = load_config(tmp_path)
    assert cfg.ingest.pair_tolerance_ms == 25.0 and cfg.ingest.pair_tolerance_ns == 25_000_000
