"""The realtime command's UDP options: a bad peer or key is one clear error line, exit status 2."""

import pytest
from typer.testing import CliRunner

from surrosim.cli import app

runner = CliRunner()


@pytest.mark.parametrize(("args", "message"), [
    (["--udp-in", "127.0.0.1:0", "--udp-peer", "localhost"], "--udp-peer: 'localhost' is not HOST:PORT"),
    (["--udp-in", "127.0.0.1:0", "--udp-peer", "10.0.0.5:99999"], "--udp-peer: '10.0.0.5:99999' is not HOST:PORT"),
    (["--udp-in", "127.0.0.1:0", "--udp-key-file", "{tmp}/none.key"], "none.key': cannot be read"),
    (["--udp-in", "127.0.0.1:0", "--udp-key-file", "{tmp}/short.key"], "has 5 bytes; expected at least 16"),
    (["--udp-peer", "127.0.0.1:5601"], "--udp-peer needs --udp-in"),
    (["--udp-key-file", "{tmp}/short.key"], "--udp-key-file needs --udp-in"),
])
def test_realtime_refuses_bad_udp_options_in_one_line(tmp_path, args, message):
    (tmp_path / "short.key").write_text("short\n")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = runner.invoke(app, ["realtime", "--scenario", "bump", "--duration", "0.01", *args])
    assert r.exit_code == 2, r.output
    out = " ".join(r.output.split())
    assert out.startswith("error:") and message in out
    assert "Traceback" not in r.output


def test_realtime_reads_the_key_from_the_environment():
    r = runner.invoke(app, ["realtime", "--scenario", "bump", "--udp-in", "127.0.0.1:0"], env={"SURROSIM_UDP_KEY": "abc"})
    assert r.exit_code == 2 and "SURROSIM_UDP_KEY has 3 bytes; expected at least 16" in " ".join(r.output.split())
