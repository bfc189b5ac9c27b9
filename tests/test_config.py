import pytest

from peduncle.config import FilterConfig, PeduncleBoxConfig, PipelineConfig, storage_root


def test_defaults_are_the_papers_values():
    cfg = PipelineConfig()
    assert cfg.filter.cluster_tolerance_m == 0.003
    assert (cfg.filter.min_cluster_points, cfg.filter.max_cluster_points) == (5, 25_000)
    assert cfg.peduncle_box.h_offset_m == 0.050
    assert cfg.roi.shift_up_fraction == 0.5
    assert cfg.ingest.pair_tolerance_ms == 20.0 and cfg.ingest.pair_tolerance_ns == 20_000_000


def test_bad_values_fail_on_creation():
    with pytest.raises(ValueError, match="cluster_tolerance"):
        FilterConfig(cluster_tolerance_m=0)
    with pytest.raises(ValueError, match="min_cluster_points"):
        FilterConfig(min_cluster_points=10, max_cluster_points=5)
    with pytest.raises(ValueError, match="h_offset"):
        PeduncleBoxConfig(h_offset_m=-1)


def test_load_toml_and_overrides(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text("[filter]\nthreshold = 0.3\n[camera]\nwidth = 320\n")
    cfg = PipelineConfig.load(path, ["filter.min_cluster_points=7", "ingest.colour_topic=/cam/rgb"])
    assert cfg.filter.threshold == 0.3 and cfg.filter.min_cluster_points == 7
    assert cfg.camera.width == 320 and cfg.ingest.colour_topic == "/cam/rgb"
    assert PipelineConfig.from_dict(cfg.to_dict()) == cfg


def test_unknown_keys_are_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown config section"):
        PipelineConfig.from_dict({"filtre": {}})
    with pytest.raises(ValueError, match=r"unknown field.*treshold"):
        PipelineConfig.load(None, ["filter.treshold=0.2"])
    with pytest.raises(ValueError, match="section.field=value"):
        PipelineConfig.load(None, ["threshold=0.2"])


def test_storage_root(monkeypatch):
    monkeypatch.delenv("PEDUNCLE_STORAGE", raising=False)
    assert storage_root() == "storage"
    monkeypatch.setenv("PEDUNCLE_STORAGE", "/data/p")
    assert storage_root() == "/data/p"
    assert storage_root("s3://bucket/x") == "s3://bucket/x"


def test_values_are_coerced_and_type_checked():
    # each of these was a TypeError traceback, a silent tuple of characters, or accepted
    with pytest.raises(ValueError, match=r"^config camera\.fx: .*valid number.*'abc'"):
        PipelineConfig.load(None, ["camera.fx=abc"])
    with pytest.raises(ValueError, match=r"config camera\.width: .*fractional part"):
        PipelineConfig.load(None, ["camera.width=640.7"])
    assert PipelineConfig.load(None, ["ingest.cultivars=ducati"]).ingest.cultivars == ("ducati",)
    cfg = PipelineConfig.load(None, ["ingest.cultivars=ducati, mercuno", "camera.width=320"])
    assert cfg.ingest.cultivars == ("ducati", "mercuno") and cfg.camera.width == 320
    assert PipelineConfig.load(None, ["ingest.cultivars=['a', 'b']"]).ingest.cultivars == ("a", "b")
    # JSON round trip (what a flow's parameters become): lists back to tuples
    assert PipelineConfig.from_dict({"ingest": {"cultivars": ["x"]}}).ingest.cultivars == ("x",)
    # a block's own check still runs, named by its section
    with pytest.raises(ValueError, match=r"config filter: filter\.cluster_tolerance_m must be > 0"):
        PipelineConfig.load(None, ["filter.cluster_tolerance_m=0"])
    with pytest.raises(ValueError, match=r"config camera\.fx:.*; config filter\.threshold:"):
        PipelineConfig.from_dict({"filter": {"threshold": "x"}, "camera": {"fx": [1]}})


def test_environment_overrides_sit_between_the_file_and_set(tmp_path, monkeypatch):
    path = tmp_path / "cfg.toml"
    path.write_text("[filter]\nthreshold = 0.3\n")
    monkeypatch.setenv("PEDUNCLE_FILTER__THRESHOLD", "0.4")
    monkeypatch.setenv("PEDUNCLE_FILTER__MIN_CLUSTER_POINTS", "9")
    assert PipelineConfig.load(path).filter.threshold == 0.4
    assert PipelineConfig.load(path).filter.min_cluster_points == 9
    assert PipelineConfig.load(path, ["filter.threshold=0.5"]).filter.threshold == 0.5
    monkeypatch.setenv("PEDUNCLE_FILTER__TRESHOLD", "0.4")
    with pytest.raises(ValueError, match=r"unknown field.*treshold"):
        PipelineConfig.load()


def test_json_schema_names_every_section():
    from peduncle.config import config_json_schema

    schema = config_json_schema()
    assert set(schema["properties"]) == {f for f in PipelineConfig().to_dict()}


@pytest.mark.parametrize(
    "override, field",
    [
        ("roi.shift_up_fraction=-100", "roi.shift_up_fraction"),  # would build no RoI at all
        ("filter.threshold=-5", "filter.threshold"),  # scores are 0..1
        ("filter.threshold_grid_size=1000000000", "filter.threshold_grid_size"),  # memory
        ("ingest.pair_tolerance_ms=nan", "ingest.pair_tolerance_ms"),
        ("ingest.max_image_pixels=inf", "ingest.max_image_pixels"),
        ("camera.fx=inf", "camera.fx"),
        ("miniinception.threads=1.5", "miniinception.threads"),
    ],
)
def test_values_out_of_range_are_refused_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        PipelineConfig.load(None, [override])


def test_a_cultivar_may_not_be_called_all():
    from peduncle.names import check_slug

    with pytest.raises(ValueError, match="reserved"):
        check_slug("cultivar", "all")
    assert check_slug("trip", "all") == "all"  # only the cultivar's aggregate is called so


def test_a_config_that_is_no_toml_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(ValueError, match=f"config {tmp_path}: Is a directory"):
        PipelineConfig.load(tmp_path)
    import os

    os.mkfifo(fifo := tmp_path / "fifo.toml")  # before: the read blocked for good
    with pytest.raises(ValueError, match="fifo.toml: not a regular file"):
        PipelineConfig.load(fifo)
    (bad := tmp_path / "bad.toml").write_text("camera = [\n")
    with pytest.raises(ValueError, match="bad.toml: not valid TOML"):
        PipelineConfig.load(bad)
    with pytest.raises(ValueError, match="no-such.toml: No such file"):
        PipelineConfig.load(tmp_path / "no-such.toml")
    (loose := tmp_path / "loose.toml").write_text('split = "all"\n[filter]\nthreshold = 0.5\n')
    with pytest.raises(ValueError, match=r"loose.toml: 'split' not in a \[section\]"):
        PipelineConfig.load(loose)  # sweep 4, H6: once "dictionary update sequence element #0"


def test_a_bad_environment_variable_is_named(monkeypatch):
    """Before: 'unknown field(s) in [filter]' with nothing to look for without --config/--set."""
    monkeypatch.setenv("PEDUNCLE_FILTER__TRESHOLD", "0.4")
    with pytest.raises(
        ValueError, match=r"treshold.*from the environment: PEDUNCLE_FILTER__TRESHOLD"
    ):
        PipelineConfig.load()
    monkeypatch.delenv("PEDUNCLE_FILTER__TRESHOLD")
    monkeypatch.setenv("PEDUNCLE_FILTER__THRESHOLD", "0.4")
    with pytest.raises(ValueError) as bad_override:  # the override's fault: no env blamed
        PipelineConfig.load(None, ["filter.threshold=abc"])
    assert "environment" not in str(bad_override.value)


def test_a_trip_may_not_be_called_study(tmp_path):
    """Sweep 5, K7: a trip `study` shared reports/study/ with the study's report: its report
    deleted study.html, its retirement study.json."""
    from peduncle.cli import main
    from peduncle.names import check_slug

    with pytest.raises(ValueError, match="reports/study/"):
        check_slug("trip", "study")
    assert check_slug("cultivar", "study") == "study"
    with pytest.raises(SystemExit) as exc:  # a usage error of the command line
        main(["simulate", str(tmp_path / "t"), "--trip", "study"])
    assert exc.value.code == 2


def test_a_boolean_for_a_number_is_refused(tmp_path):
    # sweep 11: TOML `threshold = true` became 1.0, `min_cluster_points = true` 1, unsaid
    for override in ("filter.threshold=true", "filter.min_cluster_points=false"):
        with pytest.raises(ValueError, match=r"config filter\.\w+: a number, not a boolean"):
            PipelineConfig.load(None, [override])
    path = tmp_path / "c.toml"
    path.write_text("[filter]\nthreshold = true\n")
    with pytest.raises(ValueError, match="a number, not a boolean"):
        PipelineConfig.load(path)


def test_an_environment_variable_with_one_underscore_is_refused(monkeypatch):
    # sweep 11: PEDUNCLE_FILTER_THRESHOLD=0.4 had no effect and no word
    monkeypatch.setenv("PEDUNCLE_FILTER_THRESHOLD", "0.4")
    with pytest.raises(ValueError, match="PEDUNCLE_FILTER__THRESHOLD .two underscores"):
        PipelineConfig.load()
    monkeypatch.delenv("PEDUNCLE_FILTER_THRESHOLD")
    monkeypatch.setenv("PEDUNCLE_STORAGE", "/tmp/x")  # not a config field: left alone
    monkeypatch.setenv("PEDUNCLE_FILTER__THRESHOLD", "0.4")
    assert PipelineConfig.load().filter.threshold == 0.4
