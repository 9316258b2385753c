"""Schema fuzzing of the sandbox's REST API, longer than the suite's (``tests/app/test_fuzz.py``):
schemathesis's command line against a real server on 127.0.0.1.

The server (``create_app`` over a temporary workspace, the tick thread on, so that ``play``
really plays) runs in this process under uvicorn; ``st run`` sends every operation of its
OpenAPI document, writes included, through the examples, coverage (boundary values) and fuzzing
phases, valid and invalid data, and checks each response: no server error, a documented status
code and content type, and the documented schema. Afterwards the live world must be finite
(every number of ``GET /api/state``). Prints: operations covered, test cases run, failures, the
status codes met, and the world check.

Run: ``python bench/fuzz_api.py [--examples 200] [--max-seconds 600] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from xml.etree import ElementTree

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import uvicorn  # noqa: E402
from hamron_app.server import create_app  # noqa: E402

from hamron.ports import free_port, listening  # noqa: E402

CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


def non_finite(value, path: str = "") -> list[str]:
    """Paths of the numbers in a JSON value that are not finite, or nulls where numbers were."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in non_finite(v, f"{path}.{k}")]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in ([f"{path}[{i}]"] if v is None else non_finite(v, f"{path}[{i}]"))]
    return [path] if isinstance(value, float) and not math.isfinite(value) else []


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=30) as r:
        return r.status, json.loads(r.read())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=200, help="test cases per operation and phase (at most)")
    ap.add_argument("--max-seconds", type=int, default=600, help="time budget of the whole run")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="hamron-fuzz-") as tmp:
        tmp = Path(tmp)
        (tmp / "workspace").mkdir()
        port = free_port()
        app = create_app("paper_default", viser_port=free_port(), workspace=tmp / "workspace", tick=True)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 60
        while not listening("127.0.0.1", port) and time.monotonic() < deadline:
            time.sleep(0.1)
        base = f"http://127.0.0.1:{port}"
        shipped_before = sorted(e["name"] for e in get_json(f"{base}/api/scenarios")[1] if e["shipped"])
        junit = tmp / "junit.xml"
        ndjson = tmp / "events.ndjson"
        cmd = [
            sys.executable, "-m", "schemathesis.cli", "run", f"{base}/openapi.json",
            "--checks", CHECKS, "--phases", "examples,coverage,fuzzing",
            "--max-examples", str(args.examples), "--seed", str(args.seed), "--max-time", str(args.max_seconds),
            "--continue-on-failure", "--request-timeout", "60", "--no-color",
            "--report", "junit,ndjson", "--report-junit-path", str(junit), "--report-ndjson-path", str(ndjson),
        ]  # fmt: skip
        t0 = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True, env=os.environ | {"SCHEMATHESIS_TELEMETRY": "false"})
        seconds = time.perf_counter() - t0
        out = run.stdout
        problems = min((i for i in (out.find("=== ERRORS"), out.find("=== FAILURES")) if i >= 0), default=len(out))
        print(out[problems : problems + 20000] if problems < len(out) else "", out[out.find("=== SUMMARY") :], sep="\n")
        if run.returncode not in (0, 1):
            print(run.stderr[-3000:])

        statuses: collections.Counter[int] = collections.Counter()
        for line in ndjson.read_text().splitlines() if ndjson.exists() else []:
            for code in re.findall(r'"status_code":\s*(\d{3})', line):
                statuses[int(code)] += 1
        cases = sum(statuses.values())
        tree = ElementTree.parse(junit).getroot() if junit.exists() else None
        operations = len(tree.findall(".//testcase")) if tree is not None else 0
        failed = [tc.get("name") for tc in tree.findall(".//testcase") if tc.find("failure") is not None or tc.find("error") is not None] if tree is not None else []
        code, state = get_json(f"{base}/api/state")
        bad = non_finite(state)
        shipped_after = sorted(e["name"] for e in get_json(f"{base}/api/scenarios")[1] if e["shipped"])
        server.should_exit = True
        thread.join(timeout=10)

    documented = sum(len(item) for item in app.openapi()["paths"].values())
    print(f"operations covered: {operations} of {documented} documented")
    print(f"test cases run: {cases} in {seconds:.0f} s (status codes: {dict(sorted(statuses.items()))})")
    print(f"operations with failures: {len(failed)} {failed}")
    print(f"live world after the run: GET /api/state {code}, non-finite numbers: {len(bad)} {bad[:5]}")
    print(f"shipped scenarios still listed: {shipped_after == shipped_before} ({len(shipped_after)})")
    ok = run.returncode == 0 and not failed and not bad and code == 200 and shipped_after == shipped_before
    print("result:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
