"""Acquisition benchmark: offline features vs NeuroKit2, streaming CPU share, raw-chunk latency.

Run with ``.venv/bin/python tests/bench/acquisition.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Every case runs in a fresh *worker process* (spawned, killed by pid when it
overruns). Offline variants are interleaved within their worker (the order rotates
every repetition) and the medians reported, so that the ours/NeuroKit2 ratio is
measured under the same load. Nothing is asserted: the goals are printed as
PASS/MISS lines and recorded in the JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import (
    CaseFailed,
    free_port,
    machine,
    median,
    run_in_worker,
    table,
    write_json,
)
from benchlib import Worker as _Worker

DATA = Path(__file__).resolve().parents[1] / "data"  # tests/data (tests.support.DATA)
MITDB = DATA / "mitdb_100" / "100.hea"
EVENTRELATED = DATA / "nk_bio_eventrelated_100hz.csv"
RAW_KEY = "bench/acq/raw/physio"

# the variables compared with NeuroKit2: (our name, label)
COMPARED = (
    ("n_beats", "R peaks"),
    ("mean_hr_bpm", "mean HR, bpm"),
    ("sdnn_ms", "SDNN, ms"),
    ("rmssd_ms", "RMSSD, ms"),
    ("lf_ms2", "LF, ms²"),
    ("hf_ms2", "HF, ms²"),
    ("scl_mean_us", "SCL mean, µS"),
    ("n_scr", "SCR count"),
    ("scr_amp_mean_us", "SCR amp. mean, µS"),
    ("resp_rate_mean_bpm", "breathing rate, /min"),
)
GOAL_SPEEDUP = 3.0
GOAL_CPU = {"4 ch × 1 kHz": 0.05, "64 ch × 2 kHz": 0.50}
STREAMS = {  # label -> (rate, total channels); the 4 physio roles come first
    "4 ch × 1 kHz": (1000.0, 4),
    "64 ch × 2 kHz": (2000.0, 64),
}
CHUNK_S = 0.02
WINDOW_S, STEP_S = 60.0, 5.0

# ---------------------------------------------------------------------------
# Worker processes
# ---------------------------------------------------------------------------


_MODULE = Path(__file__).stem  # what a spawned worker imports to find its op


def Worker(op: str, **kwargs: Any) -> _Worker:
    """A spawned process running this module's ``op`` (benchlib.Worker)."""
    return _Worker(_MODULE, op, daemon=True, **kwargs)


def in_worker(op: str, timeout: float, **kwargs: Any) -> dict[str, Any] | None:
    """Run this module's ``op`` in a fresh process; its ``result`` (None if it failed)."""
    return run_in_worker(_MODULE, op, timeout, daemon=True, **kwargs)


# ---------------------------------------------------------------------------
# 1. Offline: our cores against NeuroKit2 on the same arrays
# ---------------------------------------------------------------------------


def load_input(name: str) -> tuple[np.ndarray, float, dict[str, int]]:
    from services.acquisition.offline import load_recording

    if name == "mitdb_100":
        return load_recording(MITDB, rate=None, columns={"ECG": "MLII"})
    return load_recording(
        EVENTRELATED, rate=100.0, columns={"ECG": "ECG", "EDA": "EDA", "RSP": "RSP"}
    )


def ours(data: np.ndarray, rate: float, channels: dict[str, int]) -> dict[str, float]:
    from services.acquisition.features import physio_offline

    w = physio_offline(data, rate, channels).windows[0]
    out = {n: float(w[n]) for n, _ in COMPARED if n in w.names}
    out.update(n_beats=float(w.n_beats), n_scr=float(w.n_scr), n_breaths=float(w.n_breaths))
    if "EDA" not in channels:
        out.update(n_scr=math.nan)
    if "ECG" not in channels:
        out.update(n_beats=math.nan)
    return out


def neurokit(data: np.ndarray, rate: float, channels: dict[str, int]) -> dict[str, float]:
    """NeuroKit2's shortest path to the same variables (no ecg_process: no delineation)."""
    import neurokit2 as nk

    out = {n: math.nan for n, _ in COMPARED}
    if "ECG" in channels:
        ecg = data[:, channels["ECG"]]
        clean = nk.ecg_clean(ecg, sampling_rate=rate)
        _, info = nk.ecg_peaks(clean, sampling_rate=rate)
        peaks = info["ECG_R_Peaks"]
        ht = nk.hrv_time(peaks, sampling_rate=rate)
        hf = nk.hrv_frequency(peaks, sampling_rate=rate, normalize=False)
        out.update(
            n_beats=float(len(peaks)),
            mean_hr_bpm=60_000.0 / float(ht["HRV_MeanNN"].iloc[0]),
            sdnn_ms=float(ht["HRV_SDNN"].iloc[0]),
            rmssd_ms=float(ht["HRV_RMSSD"].iloc[0]),
            lf_ms2=float(hf["HRV_LF"].iloc[0]),
            hf_ms2=float(hf["HRV_HF"].iloc[0]),
        )
    if "EDA" in channels:
        sig, info = nk.eda_process(data[:, channels["EDA"]], sampling_rate=rate)
        amps = np.asarray(info["SCR_Amplitude"], dtype=float)
        out.update(
            scl_mean_us=float(sig["EDA_Clean"].mean()),
            n_scr=float(len(info["SCR_Peaks"])),
            scr_amp_mean_us=float(np.nanmean(amps)) if len(amps) else math.nan,
        )
    if "RSP" in channels:
        sig, info = nk.rsp_process(data[:, channels["RSP"]], sampling_rate=rate)
        pk = np.asarray(info["RSP_Peaks"], dtype=float)
        # our definition: 60 / mean breath duration (peak to peak)
        out["resp_rate_mean_bpm"] = (
            60.0 * rate / float(np.mean(np.diff(pk))) if len(pk) > 1 else math.nan
        )
        out["nk_rsp_rate_signal_mean"] = float(sig["RSP_Rate"].mean())
    return out


def offline_case(conn: Any, name: str, reps: int) -> None:
    import warnings

    warnings.filterwarnings("ignore")
    import neurokit2  # noqa: F401 -- imported before the clock starts

    data, rate, channels = load_input(name)
    fns = {"ours": ours, "neurokit2": neurokit}
    values = {k: fn(data, rate, channels) for k, fn in fns.items()}  # warm-up, and the numbers
    times: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for rep in range(reps):
        order = list(fns) if rep % 2 == 0 else list(fns)[::-1]
        for k in order:
            c0, t0 = time.process_time(), time.perf_counter()
            fns[k](data, rate, channels)
            times[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    conn.send(
        {
            "result": dict(
                samples=len(data),
                rate=rate,
                duration_s=len(data) / rate,
                channels=channels,
                values=values,
                wall_s=times,
                cpu_s=cpu,
                ratios=[n / o for o, n in zip(times["ours"], times["neurokit2"], strict=True)],
            )
        }
    )


# ---------------------------------------------------------------------------
# 2. CPU share of streaming: the service's per-chunk work without the network
# ---------------------------------------------------------------------------


def streaming_case(
    conn: Any, rate: float, n_channels: int, warm_s: float, measure_s: float
) -> None:
    from common import messages as m
    from common.devices.base import DeviceChunk, DeviceInfo, to_sample_chunk
    from services.acquisition.devices.simulated import SimulatedAmplifier
    from services.acquisition.features import PhysioFeatureExtractor

    roles = ("ECG", "EDA", "RSP", "TEMP")
    amp = SimulatedAmplifier(rate=rate, channels=roles, seed=1, chunk_s=CHUNK_S)
    extra = n_channels - len(roles)
    info = amp.info
    if extra > 0:  # the other channels are raw only: EEG-like noise, cycled from one block
        names = (*roles, *(f"X{i:02d}" for i in range(extra)))
        info = DeviceInfo(
            name="physio",
            channels=names,
            units=(*info.units, *("uV",) * extra),
            rate=rate,
            source="sim",
        )
        block_n = amp.chunk_n * 50
        noise = np.random.default_rng(2).normal(0, 10, (block_n, extra)).astype(np.float32)
    ext = PhysioFeatureExtractor(rate=rate, channels={r: i for i, r in enumerate(roles)})
    amp.start(start_ns=0)
    chunk_ns = round(CHUNK_S * 1e9)
    stages = {"device": 0.0, "features": 0.0, "windows": 0.0, "encode": 0.0}
    seq, next_window, windows = 0, WINDOW_S, 0
    total_s = warm_s + measure_s
    now_ns = 0
    measuring = False
    cpu0 = wall0 = 0.0
    nbytes = 0
    pt = time.process_time
    while True:
        now_ns += chunk_ns
        if not measuring and now_ns >= warm_s * 1e9:
            measuring = True
            stages = dict.fromkeys(stages, 0.0)
            cpu0, wall0, windows, nbytes = pt(), time.perf_counter(), 0, 0
            start_sample = amp.samples_read
        if now_ns > total_s * 1e9:
            break
        c0 = pt()
        chunks = amp.read(now_ns)
        if extra > 0:
            out = []
            for ch in chunks:
                j = ch.first_sample % block_n
                raw = noise[j : j + len(ch.data)]
                if len(raw) < len(ch.data):
                    raw = noise[: len(ch.data)]
                out.append(DeviceChunk(ch.t0_ns, ch.first_sample, np.hstack((ch.data, raw))))
            chunks = out
        c1 = pt()
        stages["device"] += c1 - c0
        for ch in chunks:
            c0 = pt()
            msg = to_sample_chunk(ch, info)
            msg.seq, msg.t_ns = seq, time.time_ns()  # as Publisher.put stamps it
            nbytes += len(m.encode(msg))
            seq += 1
            c1 = pt()
            ext(ch.data[:, :4], ch.first_sample)
            c2 = pt()
            stages["encode"] += c1 - c0
            stages["features"] += c2 - c1
        c0 = pt()
        now_s = amp.samples_read / rate
        while now_s >= next_window:
            ext.window(next_window - WINDOW_S, next_window)
            next_window += STEP_S
            windows += 1
        stages["windows"] += pt() - c0
    cpu = pt() - cpu0
    wall = time.perf_counter() - wall0
    signal_s = (amp.samples_read - start_sample) / rate
    conn.send(
        {
            "result": dict(
                rate=rate,
                channels=n_channels,
                signal_s=signal_s,
                warmup_s=warm_s,
                cpu_s=cpu,
                wall_s=wall,
                share=cpu / signal_s,
                realtime_factor=signal_s / wall,
                stages={k: v / signal_s for k, v in stages.items()},
                windows=windows,
                bytes_per_s=nbytes / signal_s,
            )
        }
    )


# ---------------------------------------------------------------------------
# 3. Raw chunk publish -> subscriber latency over zenoh, two processes
# ---------------------------------------------------------------------------


def zsettings(listen_port: int, connect_port: int | None) -> Any:
    from common.config import ZenohSettings

    return ZenohSettings(
        mode="peer",
        listen=(f"tcp/127.0.0.1:{listen_port}",),
        connect=(f"tcp/127.0.0.1:{connect_port}",) if connect_port else (),
        multicast=False,
    )


def latency_sub(conn: Any, port: int, n: int) -> None:
    from common import messages as m
    from common.bus import Bus

    async def main() -> None:
        async with await Bus.open(zsettings(port, None)) as bus:
            sub = bus.subscribe(RAW_KEY, m.SampleChunk, delivery="fifo", maxlen=4096)
            lat: list[int] = []
            age: list[int] = []

            async def consume() -> None:
                async for batch in sub.batches():
                    now = time.time_ns()
                    for c in batch:
                        lat.append(now - c.t_ns)
                        last_due = c.t0_ns + round((c.data.shape[0] - 1) * 1e9 / c.rate)
                        age.append(now - last_due)
                    if len(lat) >= n:
                        return

            task = asyncio.create_task(consume())
            conn.send({"ready": True})
            # stop at n, or 1 s after the last arrival, or 10 s without any
            last, t_last = 0, time.monotonic()
            while not task.done():
                await asyncio.wait({task}, timeout=0.1)
                if len(lat) != last:
                    last, t_last = len(lat), time.monotonic()
                if time.monotonic() - t_last > (1.0 if lat else 10.0):
                    task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            conn.send({"result": dict(latency_ns=lat, age_ns=age)})

    asyncio.run(main())


def latency_pub(conn: Any, port: int, peer: int, duration_s: float) -> None:
    from common import messages as m
    from common.bus import Bus
    from common.devices.base import to_sample_chunk
    from services.acquisition.devices.simulated import SimulatedAmplifier

    async def main() -> None:
        async with await Bus.open(zsettings(port, peer)) as bus:
            pub = bus.publisher(RAW_KEY, m.SampleChunk, congestion="drop")
            if not await pub.wait_matched(10.0):
                raise RuntimeError("publisher found no subscriber")
            await asyncio.sleep(0.2)  # let the route settle (the first puts can be lost)
            amp = SimulatedAmplifier(rate=1000.0, seed=3, chunk_s=CHUNK_S)
            amp.start()
            info, sent = amp.info, 0
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:  # the service's loop: read what is due, sleep
                for chunk in amp.read(time.time_ns()):
                    pub.put(to_sample_chunk(chunk, info))
                    sent += 1
                await asyncio.sleep(CHUNK_S)
            amp.stop()
            conn.send({"sent": sent})

    asyncio.run(main())


def latency_case(duration_s: float) -> dict[str, Any] | None:
    sub_port, pub_port = free_port(), free_port()
    n = int(duration_s / CHUNK_S) + 10
    sub = Worker("latency_sub", port=sub_port, n=n)
    pub: Worker | None = None
    try:
        sub.expect("ready", 30)
        pub = Worker("latency_pub", port=pub_port, peer=sub_port, duration_s=duration_s)
        sent = pub.expect("sent", duration_s + 30)
        res = sub.expect("result", 15)
        res["sent"] = sent
        return res  # type: ignore[no-any-return]
    except CaseFailed as exc:
        print(f"  ! latency: {str(exc).strip().splitlines()[-1]}", file=sys.stderr, flush=True)
        sub.kill()
        if pub is not None:
            pub.kill()
        return None
    finally:
        sub.stop()
        if pub is not None:
            pub.stop()


def percentiles_us(values_ns: list[int], skip: int) -> dict[str, float]:
    v = np.asarray(values_ns[skip:], dtype=float) / 1e3
    if len(v) == 0:
        return dict(n=0, p50=math.nan, p90=math.nan, p99=math.nan, max=math.nan)
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return dict(n=len(v), p50=float(p50), p90=float(p90), p99=float(p99), max=float(v.max()))


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt(x: float, digits: int = 4) -> str:
    if x != x:
        return "—"
    return f"{x:.{digits}g}" if abs(x) < 1e5 else f"{x:.0f}"


def rel(a: float, b: float) -> float:
    return (a - b) / abs(b) if b == b and a == a and b != 0 else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/acquisition.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run")
    args = ap.parse_args(argv)
    quick = args.quick
    off_reps = 1 if quick else 5
    stream_reps = 1 if quick else 3
    warm_s, measure_s = (WINDOW_S, 20.0) if quick else (WINDOW_S, 60.0)
    lat_reps, lat_s = (1, 2.0) if quick else (3, 5.0)
    started = time.monotonic()
    info = machine(("eclipse-zenoh", "msgspec", "numpy", "scipy", "neurokit2"))
    print(
        f"acquisition benchmark ({'quick' if quick else 'full'}): {info['nproc']} CPUs, "
        f"Python {info['python']}, {info['versions']}",
        flush=True,
    )

    # 1. offline
    offline: dict[str, Any] = {}
    for name in ("mitdb_100", "bio_eventrelated"):
        res = in_worker("offline_case", 600, name=name, reps=off_reps)
        offline[name] = res
        print(f"  offline {name} done at {time.monotonic() - started:.0f} s", flush=True)

    # 2. streaming CPU share (configurations interleaved, each run in a fresh process)
    stream_runs: dict[str, list[dict[str, Any] | None]] = {k: [] for k in STREAMS}
    for rep in range(stream_reps):
        labels = list(STREAMS) if rep % 2 == 0 else list(STREAMS)[::-1]
        for label in labels:
            rate, nch = STREAMS[label]
            res = in_worker(
                "streaming_case", 900, rate=rate, n_channels=nch, warm_s=warm_s, measure_s=measure_s
            )
            stream_runs[label].append(res)
        print(
            f"  streaming repetition {rep + 1}/{stream_reps} done at "
            f"{time.monotonic() - started:.0f} s",
            flush=True,
        )

    # 3. latency
    lat_runs: list[dict[str, Any] | None] = []
    for rep in range(lat_reps):
        lat_runs.append(latency_case(lat_s))
        print(
            f"  latency repetition {rep + 1}/{lat_reps} done at {time.monotonic() - started:.0f} s",
            flush=True,
        )

    # -- summaries
    goals: list[dict[str, Any]] = []
    offline_summary: dict[str, Any] = {}
    for name, res in offline.items():
        if res is None:
            offline_summary[name] = None
            continue
        ours_s, nk_s = median(res["wall_s"]["ours"]), median(res["wall_s"]["neurokit2"])
        ratio = median(res["ratios"])
        vals = res["values"]
        compared = {
            n: dict(
                ours=vals["ours"].get(n, math.nan), neurokit2=vals["neurokit2"].get(n, math.nan)
            )
            for n, _ in COMPARED
        }
        for v in compared.values():
            v["rel_diff"] = rel(v["ours"], v["neurokit2"])
        offline_summary[name] = dict(
            duration_s=res["duration_s"],
            rate=res["rate"],
            channels=res["channels"],
            ours_s=ours_s,
            neurokit2_s=nk_s,
            speedup=ratio,
            variables=compared,
            runs=res,
        )
        goals.append(
            dict(
                goal=f"offline {name}: ours ≥ {GOAL_SPEEDUP:g}× faster than NeuroKit2",
                value=ratio,
                target=GOAL_SPEEDUP,
                unit="×",
                met=bool(ratio == ratio and ratio >= GOAL_SPEEDUP),
            )
        )
    stream_summary: dict[str, Any] = {}
    for label, runs in stream_runs.items():
        good = [r for r in runs if r]
        share = median([r["share"] for r in good])
        stream_summary[label] = dict(
            share=share,
            realtime_factor=median([r["realtime_factor"] for r in good]),
            stages={
                k: median([r["stages"][k] for r in good])
                for k in (good[0]["stages"] if good else {})
            },
            bytes_per_s=median([r["bytes_per_s"] for r in good]),
            windows=good[0]["windows"] if good else 0,
            runs=runs,
        )
        target = GOAL_CPU[label]
        rtf = stream_summary[label]["realtime_factor"]
        met = share == share and share <= target and rtf > 1.0
        goals.append(
            dict(
                goal=f"streaming {label}, features on: ≤ {target * 100:g} % of one core"
                + (" and keeps up" if target >= 0.5 else ""),
                value=share * 100,
                target=target * 100,
                unit="%",
                met=bool(met),
            )
        )
    lat_good = [r for r in lat_runs if r]
    skip = 5  # the first chunks carry start-up costs
    lat_each = [percentiles_us(r["latency_ns"], skip) for r in lat_good]
    age_each = [percentiles_us(r["age_ns"], skip) for r in lat_good]
    latency = dict(
        put_to_receive_us={
            k: median([e[k] for e in lat_each]) for k in ("p50", "p90", "p99", "max")
        },
        sample_age_us={k: median([e[k] for e in age_each]) for k in ("p50", "p90", "p99", "max")},
        received=[len(r["latency_ns"]) for r in lat_good],
        sent=[r["sent"] for r in lat_good],
        runs=[dict(latency=a, age=b) for a, b in zip(lat_each, age_each, strict=True)],
    )

    # -- print
    print()
    print(
        f"Offline extraction, whole recording as one window: median of {off_reps} run(s), "
        "interleaved; speed-up = median of paired NeuroKit2/ours"
    )
    rows = []
    for name, s in offline_summary.items():
        if s is None:
            rows.append([name, "failed", "", "", ""])
            continue
        rows.append(
            [
                name,
                f"{s['duration_s']:.0f} s @ {s['rate']:g} Hz, {'+'.join(s['channels'])}",
                f"{s['ours_s'] * 1e3:.0f}",
                f"{s['neurokit2_s'] * 1e3:.0f}",
                f"{s['speedup']:.2f}×",
            ]
        )
    print(table(["recording", "input", "ours ms", "NeuroKit2 ms", "speed-up"], rows, left=2))
    print()
    print("Same numbers? ours vs NeuroKit2 on the same input (rel. diff = (ours − NK) / NK)")
    header = ["variable"]
    for name in offline_summary:
        header += [f"{name} ours", "NK", "rel."]
    rows = []
    for n, label in COMPARED:
        row = [label]
        for s in offline_summary.values():
            v = (
                s["variables"][n]
                if s
                else {"ours": math.nan, "neurokit2": math.nan, "rel_diff": math.nan}
            )
            r = v["rel_diff"]
            row += [fmt(v["ours"]), fmt(v["neurokit2"]), "—" if r != r else f"{r * 100:+.1f} %"]
        rows.append(row)
    print(table(header, rows))
    print()
    print(
        f"Streaming CPU share (CPU-s per signal-s = share of one core), median of {stream_reps}; "
        f"{measure_s:g} s measured after {warm_s:g} s, {CHUNK_S * 1e3:g} ms chunks, "
        f"windows of {WINDOW_S:g} s every {STEP_S:g} s"
    )
    rows = []
    for label, s in stream_summary.items():
        st = s["stages"]
        rows.append(
            [
                label,
                f"{s['share'] * 100:.2f} %",
                *(
                    f"{st.get(k, math.nan) * 100:.2f} %"
                    for k in ("device", "features", "windows", "encode")
                ),
                f"{s['realtime_factor']:.0f}×",
                f"{s['bytes_per_s'] / 1e3:.0f} kB/s",
            ]
        )
    print(
        table(
            ["stream", "total", "device", "features", "windows", "encode", "× real time", "wire"],
            rows,
        )
    )
    print()
    print(
        f"Raw SampleChunk latency over zenoh (TCP 127.0.0.1, two processes, 4 ch × 1 kHz, "
        f"{CHUNK_S * 1e3:g} ms chunks at the real rate, {lat_s:g} s), µs, median of {len(lat_good)}"
    )
    rows = []
    for key, label in (
        ("put_to_receive_us", "Publisher.put → decoded at subscriber"),
        ("sample_age_us", "last sample due → decoded at subscriber"),
    ):
        e = latency[key]
        rows.append([label, *(fmt(e[k], 4) for k in ("p50", "p90", "p99", "max"))])
    print(table(["latency", "p50", "p90", "p99", "max"], rows))
    print(
        f"received {latency['received']} of sent {latency['sent']} chunks "
        f"(the first {skip} left out of the percentiles)"
    )
    print()
    for g in goals:
        v = g["value"]
        print(
            f"{'PASS' if g['met'] else 'MISS'}  {g['goal']}: "
            f"{'n/a' if v != v else f'{v:.2f}' + (' ' if g['unit'] == '%' else '') + g['unit']}"
        )
    failed = (
        sum(r is None for r in offline.values())
        + sum(r is None for runs in stream_runs.values() for r in runs)
        + sum(r is None for r in lat_runs)
    )
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    print(f"total {wall:.0f} s")

    doc = dict(
        benchmark="acquisition",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        wall_s=round(wall, 1),
        machine=info,
        setup=dict(
            offline_repetitions=off_reps,
            streaming=dict(
                repetitions=stream_reps,
                warmup_s=warm_s,
                measured_s=measure_s,
                chunk_s=CHUNK_S,
                window_s=WINDOW_S,
                step_s=STEP_S,
            ),
            latency=dict(
                repetitions=lat_reps,
                duration_s=lat_s,
                skipped_first=skip,
                transport="two processes, peer to peer, TCP 127.0.0.1, multicast off",
            ),
        ),
        offline=offline_summary,
        streaming=stream_summary,
        latency=latency,
        goals=goals,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
