"""The runner: loopback runs driven by the reference client, offline replay equality, Ctrl-C."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.realtime import (
    ArrayInput,
    InputSender,
    LiveStatus,
    StateReceiver,
    UdpInputSource,
    UdpStatePublisher,
    input_ranges,
    read_recording,
    run_realtime,
)

from .standins import Interrupting, KinematicCar, block_model


def replay(model, recording) -> np.ndarray:
    """Offline simulation of the inputs as applied per step, from the same reset."""
    model.reset(recording.initial_inputs)
    return np.vstack([np.asarray(model.step(u)).reshape(1, -1) for u in recording.inputs])


def test_array_run_records_what_an_offline_run_gives():
    U = np.column_stack([np.linspace(0, 60, 400), np.r_[np.zeros(300), np.full(100, 80.0)],
                         0.3 * np.sin(np.linspace(0, 6, 400))])
    res = run_realtime(KinematicCar(), ArrayInput(U))
    r, rec = res.report, res.recording
    assert r.steps == 400 and r.sim_s == pytest.approx(0.4) and not r.interrupted
    assert r.input_packets is None and r.skipped + r.steps >= 400
    assert np.array_equal(rec.inputs, U)
    assert np.array_equal(rec.time, np.arange(400) * 1e-3)
    assert np.array_equal(rec.outputs, replay(KinematicCar(), rec))
    assert rec.lateness.shape == rec.compute.shape == (400,) and (rec.compute > 0).all()
    assert set(r.to_dict()) >= {"misses", "lateness_us", "compute_us", "real_time_factor"}


def test_a_system_model_runs_and_equals_an_offline_run():
    U = np.sin(np.linspace(0, 3, 300)).reshape(-1, 1) * 5.0
    model = block_model()
    res = run_realtime(model, ArrayInput(U), duration=0.25)
    assert res.report.steps == 250
    assert np.array_equal(res.recording.inputs, U[:250])
    np.testing.assert_array_equal(res.recording.outputs, replay(model, res.recording))
    assert res.recording.outputs[0, 1] == 0.5  # the reset state: the warm-up step was undone


def test_client_drives_a_2s_loopback_run_and_garbage_is_survived():
    model = KinematicCar()
    src = UdpInputSource("127.0.0.1:0", model.input_names, ranges=input_ranges(model))
    rx = StateReceiver("127.0.0.1:0")
    pub = UdpStatePublisher(rx.address, model.output_names, dt=model.dt, decimation=10)
    sent = {"good": [], "garbage": 0, "out_of_range": 0, "stale": 0}

    def drive() -> None:
        with InputSender(src.address, model.input_names) as snd:
            for i in range(120):  # ~1.2 s at 100 Hz, then the held input finishes the run
                values = [20.0 + 0.25 * i, 0.0 if i < 80 else 50.0, 0.4 * math.sin(0.1 * i)]
                snd.send(values)
                sent["good"].append(values)
                if i % 10 == 3:
                    snd.send_raw(b"\x00garbage" * (i % 7 + 1))
                    sent["garbage"] += 1
                if i % 10 == 6:
                    snd.send([250.0, 0.0, 0.0])
                    sent["out_of_range"] += 1
                if i % 20 == 9:
                    snd.send([0.0, 0.0, 0.0], seq=1)
                    sent["stale"] += 1
                time.sleep(0.01)

    client = threading.Thread(target=drive)
    with src, rx, pub:
        client.start()
        res = run_realtime(model, src, publisher=pub, duration=2.0)
        client.join()
        samples, end = [], time.monotonic() + 2.0
        while len(samples) < res.report.published and time.monotonic() < end:
            samples += rx.receive(timeout=0.05)
    r, rec = res.report, res.recording
    assert r.steps == 2000 and not r.interrupted
    c = r.input_packets
    n_good = len(sent["good"])
    assert c["received"] == n_good + sent["garbage"] + sent["out_of_range"] + sent["stale"]
    assert c["accepted"] == n_good
    assert c["out_of_range"] == sent["out_of_range"] and c["stale"] == sent["stale"]
    assert c["short"] + c["malformed"] == sent["garbage"]
    # every applied input is the initial one or a good packet's, in order; the last one holds
    good = {tuple(v) for v in sent["good"]} | {tuple(rec.initial_inputs)}
    assert all(tuple(u) in good for u in rec.inputs)
    assert rec.inputs[-1].tolist() == sent["good"][-1]
    assert np.array_equal(rec.outputs, replay(KinematicCar(), rec))
    # the receiver got every state packet, at 1/10 of the step rate, equal to the recording
    assert r.published == 200 and r.send_errors == 0
    assert [s.step for s in samples] == list(range(0, 2000, 10))
    cols = [model.output_names.index(n) for n in rx.names]
    for s in samples[::17]:
        assert [s.values[n] for n in rx.names] == rec.outputs[s.step, cols].tolist()
        assert s.sim_time == pytest.approx(s.step * 1e-3)


def test_ctrl_c_ends_cleanly_with_report_and_recordings(tmp_path):
    U = np.tile([30.0, 0.0, 0.05], (1000, 1))
    res = run_realtime(Interrupting(at=120), ArrayInput(U), warmup=0)
    assert res.report.interrupted and res.report.steps == 120
    assert res.recording.inputs.shape == (120, 3) and res.recording.outputs.shape == (120, 7)
    report_path, rec_path = res.write(tmp_path / "run", fmt="npz")
    back = read_recording(rec_path)
    assert np.array_equal(back.outputs, res.recording.outputs)
    assert back.input_names == KinematicCar.input_names
    assert '"interrupted": true' in report_path.read_text()
    _, csv = res.write(tmp_path / "run", fmt="csv")
    lines = csv.read_text().splitlines()
    assert lines[0].split(",")[:5] == ["time", "wall_time", "lateness", "compute_time", "throttle"]
    assert len(lines) == 121
    assert np.array_equal(np.loadtxt(csv, delimiter=",", skiprows=1)[:, -7:], res.recording.outputs)


def test_live_status_reaches_the_hook():
    seen: list[LiveStatus] = []
    res = run_realtime(KinematicCar(), ArrayInput(np.zeros((600, 3))), on_status=seen.append,
                       status_every=0.1)
    assert seen and all(isinstance(s, LiveStatus) for s in seen)
    assert [s.steps for s in seen] == sorted(s.steps for s in seen)
    assert seen[-1].steps <= res.report.steps


def test_wrong_models_and_sources_are_refused():
    with pytest.raises(ValidationError, match="Model protocol"):
        run_realtime(object(), ArrayInput(np.zeros((3, 3))))
    with pytest.raises(ValidationError, match="takes 3"):
        run_realtime(KinematicCar(), ArrayInput(np.zeros((3, 2))))
    with pytest.raises(ValidationError, match="non-finite"):
        ArrayInput([[np.nan, 0.0, 0.0]])


def test_a_forged_packet_does_not_take_the_car_in_a_loopback_run():
    # the capture at small scale: one packet at sequence +2**31-1 (full throttle,
    # steering 1.5 rad) from the driver's own port, amid 300 legitimate ones
    model = KinematicCar()
    forged = [100.0, 0.0, 1.5]
    sent: list[list[float]] = []
    sender: list[tuple[str, int]] = []
    src = UdpInputSource("127.0.0.1:0", model.input_names, ranges=input_ranges(model))

    def drive() -> None:
        with InputSender(src.address, model.input_names) as snd:
            for i in range(300):
                values = [20.0 + 0.1 * i, 0.0, 0.2 * math.sin(0.05 * i)]
                snd.send(values)
                sent.append(values)
                if i == 40:
                    snd.send(forged, seq=snd.seq + 2**31 - 1)
                    sender.append(snd.address)
                time.sleep(0.0005)

    client = threading.Thread(target=drive)
    with src:
        client.start()
        res = run_realtime(model, src, duration=1.0)
        client.join()
    applied = res.recording.inputs.tolist()
    assert forged not in applied
    good = {tuple(v) for v in sent} | {tuple(res.recording.initial_inputs)}
    assert all(tuple(u) in good for u in applied)
    assert applied[-1] == sent[-1]  # the packets after the forged one kept reaching the model
    c = res.report.input_packets
    assert (c["accepted"], c["too_far_ahead"], c["stale"], c["dropped"]) == (300, 1, 0, 1)
    assert res.report.input_peer == f"127.0.0.1:{sender[0][1]}"
    assert res.report.to_dict()["input_peer"] == res.report.input_peer


def test_a_run_whose_outputs_go_non_finite_says_so_in_its_report():
    class Diverging(KinematicCar):
        def step(self, u):
            y = super().step(u)
            if self._s[0] > 0.05:            # after about 10 steps at 5 m/s
                y[0, 3] = np.nan
            return y

    U = np.zeros((50, 3))
    ok = run_realtime(KinematicCar(), ArrayInput(U)).report
    assert ok.non_finite == {"steps": 0}
    bad = run_realtime(Diverging(), ArrayInput(U)).report
    assert bad.non_finite["first_output"] == "longitudinal_velocity" and 0 < bad.non_finite["first_step"] < 50
    assert bad.non_finite["steps"] == 50 - bad.non_finite["first_step"]
    assert run_realtime(Diverging(), ArrayInput(U), record=False).report.non_finite is None
    assert bad.to_dict()["non_finite"] == bad.non_finite          # in report.json too


_LAUNCH = """
import json, sys, time
time.sleep(float(sys.argv[1]))   # what a slow start-up would take, before the run
import numpy as np
from surrosim._timing import since_launch_s
from surrosim.realtime import ArrayInput, run_realtime
from surrosim.realtime.tests.standins import KinematicCar
r = run_realtime(KinematicCar(), ArrayInput(np.zeros((300, 3)))).report
print(json.dumps({"first": r.first_step_after_launch_s, "end": since_launch_s(), "wall": r.wall_s,
                  "dict": r.to_dict()["first_step_after_launch_s"]}))
"""


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="the launch time is read from /proc")
def test_the_report_says_how_long_after_launch_the_first_step_came():
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _LAUNCH, "0.6"], capture_output=True, text=True, timeout=300, check=True)
    d = json.loads(out.stdout.strip().splitlines()[-1])
    assert d["dict"] == d["first"]
    assert d["first"] >= 0.6 - 0.02                     # the sleep came before it (clock ticks of 10 ms)
    assert d["first"] + d["wall"] <= d["end"] + 0.02    # and the run after it, before the process ended
