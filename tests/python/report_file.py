"""The ending every checker shares: the JSON report and the exit status."""
import json
import sys


def finish(out_path, report, problems, status):
    """Writes `report` with `problems` and `ok` to `out_path`, prints the problems (and the error)
    on standard error, and exits: 0 passed, 1 a check failed, 2 (`status`) the file could not be
    read or the tool failed."""
    report["problems"] = problems
    report["ok"] = status == 0 and not problems
    if status == 0 and problems:
        status = 1
    with open(out_path, "w") as f:
        json.dump(report, f, indent=1)
    for p in problems + ([report["error"]] if "error" in report else []):
        print(p, file=sys.stderr)
    sys.exit(status)
