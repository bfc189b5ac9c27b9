import json

from peduncle.cli import main


def test_simulate_and_hardness(tmp_path, capsys):
    out = tmp_path / "trip"
    assert (
        main(
            [
                "simulate",
                str(out),
                "--cultivar",
                "ducati",
                "--recordings",
                "1",
                "--frames-per-recording",
                "1",
                "--seed",
                "4",
            ]
        )
        == 0
    )
    assert len(list((out / "recordings").glob("*.mcap"))) == 1
    js = tmp_path / "h.json"
    assert (
        main(
            [
                "sim-hardness",
                "--cultivar",
                "mercuno",
                "--frames",
                "2",
                "--frames-per-recording",
                "2",
                "--json",
                str(js),
            ]
        )
        == 0
    )
    assert (
        json.loads(js.read_text())["results"]["mercuno"]["every RoI pixel is peduncle"]["recall"]
        == 1.0
    )


def test_bad_arguments_are_clear(tmp_path, capsys):
    assert main(["--set", "filter.nope=1", "simulate", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
