"""The build-map and groundtruth commands: argument and config errors name the file and problem."""


from lidarbench.cli import main


def test_missing_bag_is_reported(tmp_path, capsys):
    assert main(["build-map", str(tmp_path / "none.bag"), "--out", str(tmp_path / "out")]) == 2
    assert "none.bag: no such bag" in capsys.readouterr().err
    assert main(["groundtruth", str(tmp_path / "none.bag"), "--out", str(tmp_path / "out")]) == 2


def test_bad_config_names_file_and_line(tmp_path, capsys):
    bag = tmp_path / "x.bag"
    bag.write_bytes(b"not a bag")
    config = tmp_path / "map.json"
    config.write_text('{\n  "still": {"gyro_threshold": 0.02,}\n}\n')
    assert main(["build-map", str(bag), "--out", str(tmp_path / "out"), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "map.json:2:36: invalid JSON" in err
    config.write_text('{"merge": {"fine_resolution": 0.05, "bogus": 1}}')
    assert main(["groundtruth", str(bag), "--out", str(tmp_path / "out"), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "map.json: map.merge: unknown setting 'bogus'; MergeConfig accepts: registration_type" in err


def test_an_unreadable_bag_is_a_clear_error(tmp_path, capsys):
    bag = tmp_path / "broken.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n garbage")
    assert main(["build-map", str(bag), "--out", str(tmp_path / "out")]) == 2
    assert "broken.bag" in capsys.readouterr().err
