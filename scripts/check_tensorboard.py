#!/usr/bin/env python3
"""Check pgrl's TensorBoard event files with TensorBoard's own reader.

How to run (any venv location works; TensorFlow is not needed, TensorBoard then uses
its built-in record reader):

    python3 -m venv /tmp/tbvenv && /tmp/tbvenv/bin/pip install tensorboard
    /tmp/tbvenv/bin/python scripts/check_tensorboard.py DIR [--expect-csv FILE]

DIR is a run directory (holding files whose name contains "tfevents") or a directory
of run directories, as `tensorboard --logdir` takes it. For every run the script prints
each scalar tag with its count and first/last (step, value), as TensorBoard's
EventAccumulator loaded them.

--expect-csv FILE compares the scalars with a CSV whose header starts with `episode`:
the episode column is the step, column `return` is tag `episode/return`, `length` is
`episode/length`, and any other column NAME is `train/NAME`. Every non-empty cell must
be a scalar at that step with that value (equal once the CSV value is rounded to
float32, or within --rtol; NaN matches NaN). Tags in the files but not in the CSV are
listed, not failed. With --expect-csv, DIR must hold exactly one run.

Exit status: 0 when everything loaded (and matched); 1 when a record fails its framing
or CRC check, TensorBoard's reader loads fewer records or scalars than the files hold,
or the CSV disagrees; 2 for usage errors.

TensorBoard's loaders stop quietly at a corrupt or truncated record (they expect to be
reading files still being written), so the script also walks the record framing itself,
with TensorBoard's CRC-32C code, and requires the reader to return every record.
"""

import argparse
import csv
import math
import os
import struct
import sys

from tensorboard.backend.event_processing import event_accumulator, event_file_loader
from tensorboard.backend.event_processing import io_wrapper
from tensorboard.compat.proto import event_pb2
from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c


def find_runs(root):
    """{run directory: sorted event file paths} under root."""
    runs = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        files = sorted(
            os.path.join(dirpath, f)
            for f in filenames
            if io_wrapper.IsSummaryEventsFile(os.path.join(dirpath, f))
        )
        if files:
            runs[dirpath] = files
    return runs


def walk_records(path):
    """(records as bytes, error or None): TFRecord framing, both CRCs checked."""
    with open(path, "rb") as f:
        data = f.read()
    records = []
    pos = 0
    while pos < len(data):
        where = "%s: record %d at byte %d" % (path, len(records), pos)
        if len(data) - pos < 12:
            return records, "%s: truncated header" % where
        header = data[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (crc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
        if crc != masked_crc32c(header):
            return records, "%s: length CRC mismatch" % where
        start = pos + 12
        end = start + length
        if end + 4 > len(data):
            return records, "%s: truncated (%d data bytes declared)" % (where, length)
        body = data[start:end]
        (crc,) = struct.unpack("<I", data[end : end + 4])
        if crc != masked_crc32c(body):
            return records, "%s: data CRC mismatch" % where
        records.append(body)
        pos = end + 4
    return records, None


def check_file(path, errors):
    """{tag: number of simple_value scalars} in one file; problems go to errors."""
    walked, error = walk_records(path)
    if error:
        errors.append(error)
    loaded = list(event_file_loader.RawEventFileLoader(path).Load())
    if error and loaded == walked:
        errors.append(
            "%s: TensorBoard's reader stopped there without an error, after %d records "
            "(the dashboard would show only those)" % (path, len(loaded))
        )
    elif loaded != walked:
        errors.append(
            "%s: TensorBoard's reader returned %d records, the file frames %d%s"
            % (path, len(loaded), len(walked), " before the error" if error else "")
        )
    counts = {}
    for index, record in enumerate(loaded):
        try:
            event = event_pb2.Event.FromString(record)
        except Exception as e:  # protobuf's DecodeError, whatever its module
            errors.append("%s: record %d does not parse as an Event: %s" % (path, index, e))
            continue
        if index == 0 and not event.file_version.startswith("brain.Event:"):
            errors.append("%s: first event has no brain.Event file_version" % path)
        for value in event.summary.value:
            if value.WhichOneof("value") == "simple_value":
                counts[value.tag] = counts.get(value.tag, 0) + 1
    return counts


def load_run(run, files, errors):
    """{tag: [(step, value)]} as EventAccumulator loads the run, checked against files."""
    expected = {}
    for path in files:
        for tag, n in check_file(path, errors).items():
            expected[tag] = expected.get(tag, 0) + n
    # Keep every point: the default guidance samples 10000 scalars per tag.
    acc = event_accumulator.EventAccumulator(
        run, size_guidance=event_accumulator.STORE_EVERYTHING_SIZE_GUIDANCE
    )
    acc.Reload()
    scalars = {
        tag: [(e.step, e.value) for e in acc.Scalars(tag)]
        for tag in acc.Tags()[event_accumulator.SCALARS]
    }
    for tag in sorted(set(expected) | set(scalars)):
        got, want = len(scalars.get(tag, [])), expected.get(tag, 0)
        if got != want:
            errors.append(
                "%s: tag %s: EventAccumulator kept %d scalars, the records hold %d"
                % (run, tag, got, want)
            )
    return scalars


def tag_for_column(name):
    return {"return": "episode/return", "length": "episode/length"}.get(
        name, "train/" + name
    )


def same_value(want, got, rtol):
    if math.isnan(want) or math.isnan(got):
        return math.isnan(want) and math.isnan(got)
    if want == got:
        return True
    try:
        if struct.unpack("<f", struct.pack("<f", want))[0] == got:
            return True
    except OverflowError:  # beyond float32: only an infinity can match
        pass
    return math.isclose(want, got, rel_tol=rtol, abs_tol=0.0)


def compare_csv(path, scalars, rtol, errors):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            errors.append("%s: empty CSV" % path)
            return
        if not header or header[0].strip() != "episode":
            errors.append("%s: header must start with 'episode', got %r" % (path, header))
            return
        # pgrl's progress.csv has env_steps, which is not a TensorBoard tag.
        columns = [name.strip() for name in header[1:]]
        skipped = {i for i, c in enumerate(columns) if c == "env_steps"}
        expected = {tag_for_column(c): {} for i, c in enumerate(columns) if i not in skipped}
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(header):
                errors.append(
                    "%s:%d: %d cells, header has %d" % (path, line, len(row), len(header))
                )
                continue
            try:
                step = int(row[0])
                for i, (name, cell) in enumerate(zip(columns, row[1:])):
                    if i not in skipped and cell.strip():
                        points = expected[tag_for_column(name)]
                        if step in points:
                            errors.append("%s:%d: episode %d repeated" % (path, line, step))
                        points[step] = float(cell)
            except ValueError as e:
                errors.append("%s:%d: %s" % (path, line, e))
    for tag, want in expected.items():
        if tag not in scalars:
            errors.append("tag %s (from the CSV) is not in the event files" % tag)
            continue
        got = {}
        for step, value in scalars[tag]:
            if step in got:
                errors.append("tag %s: step %d appears more than once" % (tag, step))
            got[step] = value
        problems = []
        for step in sorted(set(want) | set(got)):
            if step not in got:
                problems.append("step %d: CSV %r, no scalar" % (step, want[step]))
            elif step not in want:
                problems.append("step %d: scalar %r, not in the CSV" % (step, got[step]))
            elif not same_value(want[step], got[step], rtol):
                problems.append("step %d: CSV %r, scalar %r" % (step, want[step], got[step]))
        if problems:
            shown = "; ".join(problems[:5])
            more = " (and %d more)" % (len(problems) - 5) if len(problems) > 5 else ""
            errors.append("tag %s disagrees with the CSV: %s%s" % (tag, shown, more))
        else:
            print("  %s: all %d points match the CSV" % (tag, len(want)))
    for tag in sorted(set(scalars) - set(expected)):
        print("  note: tag %s is not in the CSV" % tag)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dir", help="run directory, or a directory of runs")
    parser.add_argument("--expect-csv", metavar="FILE", help="CSV the scalars must match")
    parser.add_argument(
        "--rtol", type=float, default=1e-6, help="relative tolerance for --expect-csv"
    )
    args = parser.parse_args()
    if not os.path.isdir(args.dir):
        parser.error("%s is not a directory" % args.dir)
    runs = find_runs(args.dir)
    if not runs:
        print("no event files (names containing 'tfevents') under %s" % args.dir, file=sys.stderr)
        return 1
    if args.expect_csv and len(runs) != 1:
        parser.error("--expect-csv needs exactly one run, found %d" % len(runs))

    errors = []
    for run, files in runs.items():
        print("run %s (%d file%s)" % (run, len(files), "" if len(files) == 1 else "s"))
        scalars = load_run(run, files, errors)
        for tag in sorted(scalars):
            points = scalars[tag]
            if points:
                print(
                    "  %-24s %6d scalars  first (%d, %r)  last (%d, %r)"
                    % (tag, len(points), points[0][0], points[0][1], points[-1][0], points[-1][1])
                )
            else:
                print("  %-24s      0 scalars" % tag)
        if args.expect_csv:
            compare_csv(args.expect_csv, scalars, args.rtol, errors)

    for error in errors:
        print("error: " + error, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
