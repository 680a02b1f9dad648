"""`wiper-sim replay LOG`: a recorded run back through perception and scoring, or on the twin.

    wiper-sim replay LOG [--out DIR] [--twin] [--force]

Without --twin: the recorded run goes through perception and scoring again (wiper_sim.app.replay.replay_log) and
DIR/result.json is written as the live run wrote it; the command says whether the record equals the recorded one
(timings aside). With --twin: the twin follows the recorded joint trajectory (replay_twin) and DIR/twin_report.json
says how its forces and images differ from the recorded ones.

DIR defaults to runs/replay-<log name>/. Nothing is written over an existing file unless --force. A missing,
corrupted or other-format log, or a missing topic, prints one line naming the file and the byte offset or topic and
exits 2 without writing anything.

A log cut short (the recording process was killed: no footer, the chunk in progress lost) is read up to its last
complete message. One line on stderr says so: the byte it was cut at, how many complete messages came back and the
last one's topic, seq and time into the run. Then what is there is replayed (app.replay): the trial runs until the
recorded calls run out, result.json keeps the fields it had computed by then, its status says where the log ended
("truncated: the log ends at /arm/command call #4210 (servo) in the wipe phase (40 %), 41.873 s into the run; cut
at byte 30912512") and "log_truncated" holds what came back (messages, calls and frames replayed, the phase
reached). With --twin the twin follows the log as far as it goes and twin_report.json says so (its first note,
and "log_truncated").

Exit codes: 0 the replay gives the recorded record (with --twin: the twin followed the whole log); 1 it ran but
gives another record, or one whose status is not "ok" -- and so does a cut log whose data ends before its
/run/result (with --twin too): it replays, so it is not bad input, but what it gives is an incomplete trial; 2 bad
input, nothing replayed or written (a missing, corrupted or other-format log, a missing topic, a cut log without
its /run/scenario or /camera/info, an existing output without --force). A log cut only after its /run/result (in
its summary or footer) replays whole and exits as a complete log does.
"""

from __future__ import annotations

import sys
from pathlib import Path

from wiper_sim.cli.common import EXIT_FAILED, EXIT_OK, fail, write_json


def add_command(sub) -> None:
    """`wiper-sim replay` (the scenario comes from the log)."""
    p = sub.add_parser("replay", help="replay a recorded run (MCAP log) through the pipeline, or on the twin",
                       description="Run perception and scoring again on a recorded run's frames and poses and write "
                                   "the result.json the live run wrote; with --twin, drive the twin's arm through "
                                   "the recorded joint trajectory and report how forces and images differ.")
    p.add_argument("log", metavar="LOG", help="an MCAP run log written by `wiper-sim run ... --record LOG`")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default runs/replay-<log name>)")
    p.add_argument("--twin", action="store_true",
                   help="drive the twin with the recorded joint trajectory; write twin_report.json")
    p.add_argument("--force", action="store_true", help="replace an existing result.json / twin_report.json")
    p.set_defaults(func=cmd_replay)


def default_out(log: Path) -> Path:
    return Path("runs") / f"replay-{log.stem}"


def _fail(message: str) -> int:
    return fail("replay", message)


def cmd_replay(args) -> int:
    """Check the output path and the log first (exit 2, nothing written), then replay and write."""
    from wiper_sim.record import LogError
    from wiper_sim.app.replay import cut_line, open_log

    log = Path(args.log)
    out = Path(args.out) if args.out else default_out(log)
    target = out / ("twin_report.json" if args.twin else "result.json")
    if target.exists() and not args.force:
        return _fail(f"{target} exists; pass --force to replace it (nothing was written)")
    try:
        reader = open_log(log, allow_truncated=True)
        if reader.truncated_at is not None:
            print(f"wiper-sim replay: {cut_line(reader)}", file=sys.stderr)
        return _replay_twin(reader, target) if args.twin else _replay(reader, target)
    except LogError as exc:
        return _fail(str(exc).replace("\n", " "))


def _replay(reader, target: Path) -> int:
    from wiper_sim.app.replay import log_scenario, replay_log

    log_scenario(reader)  # a scenario that does not rebuild fails here, before anything runs
    outcome = replay_log(reader.path, reader)
    record = outcome.record
    write_json(target, record)
    diffs = outcome.extras["differences"]
    cut = record.get("log_truncated")
    if diffs is None and cut is not None:
        verdict = (f"the log was cut before its /run/result: {cut['calls_replayed']} of the trial's recorded calls "
                   f"and {cut['frames_replayed']} frames replayed, nothing to compare with")
    elif diffs is None:
        verdict = "the log has no /run/result to compare with"
    elif not diffs:
        verdict = "the same record as the live run (timings aside)"
    else:
        verdict = f"{len(diffs)} fields differ from the live run: " + "; ".join(diffs[:5])
    if outcome.extras["truth"]:
        truth = "with the log's ground truth"
    elif cut is not None:
        truth = "without ground truth (a twin log has it after the trial: the cut took it, or a hardware log)"
    else:
        truth = "without ground truth (a hardware log)"
    print(f"{record['status']}: azimuth {record['azimuth_est_deg']} deg estimated, normal error "
          f"{record['normal_error_deg']} deg, mist F {record.get('mist_fscore')}, alpha {record['alpha_pct']} % "
          f"(camera), {record['alpha_true_pct']} % (true); replayed {truth}; {verdict}")
    print(target)
    return EXIT_OK if record["status"] == "ok" and not diffs else EXIT_FAILED


def _replay_twin(reader, target: Path) -> int:
    from wiper_sim.app.replay import log_scenario
    from wiper_sim.app.replay_twin import replay_twin

    log_scenario(reader)
    report = replay_twin(reader.path, reader)
    write_json(target, report)
    f, im = report["forces"], report["images"]
    print(f"twin vs log: force RMS difference {f['rms_force_diff_n']} N (max {f['max_force_diff_n']} N) over "
          f"{f['n_samples']} samples; images: mean |diff| {im['mean_abs_diff_dn']['mean']} DN, PSNR "
          f"{im['psnr_db']['mean']} dB mean over {im['n_frames']} frames"
          + ("; the log was cut short, the twin followed it as far as it goes" if "log_truncated" in report else ""))
    print(target)
    cut = report.get("log_truncated")
    return EXIT_FAILED if cut is not None and not cut["result_in_log"] else EXIT_OK

