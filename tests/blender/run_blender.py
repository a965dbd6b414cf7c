"""Runs the add-on tests inside Blender (a small runner: Blender's Python has no pytest).

    blender -b --factory-startup --python-exit-code 1 -P tests/blender/run_blender.py [-- -k TEXT]

Installs and enables the add-on from the build's zip first (set the user folders to a scratch
place with $BLENDER_USER_SCRIPTS and $BLENDER_USER_CONFIG; run.sh does). Test functions are the
test_* functions of the test modules, in file order; unittest.SkipTest skips. The last line is
`N passed, M failed`; the exit status is 1 when a test failed.
"""

from __future__ import annotations

import importlib
import sys
import time
import traceback
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

MODULES = ("test_core", "test_package", "test_addon", "test_batch", "test_robustness_addon")


def main() -> int:
    arguments = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    selected = arguments[arguments.index("-k") + 1] if "-k" in arguments else ""
    harness.install_addon()
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    failures = []
    for module_name in MODULES:
        module = importlib.import_module(module_name)
        for name, test in list(vars(module).items()):
            if not name.startswith("test_") or not callable(test) or selected not in name:
                continue
            label = f"{module_name}.{name}"
            start = time.perf_counter()
            try:
                test()
            except unittest.SkipTest as exc:
                counts["skipped"] += 1
                print(f"SKIP {label}: {exc}", flush=True)
                continue
            except Exception:
                counts["failed"] += 1
                failures.append(label)
                print(f"FAIL {label}\n{traceback.format_exc()}", flush=True)
                continue
            counts["passed"] += 1
            print(f"PASS {label} ({time.perf_counter() - start:.1f} s)", flush=True)
    for label in failures:
        print(f"FAILED {label}")
    print(f"{counts['skipped']} skipped")
    print(f"{counts['passed']} passed, {counts['failed']} failed", flush=True)
    return 1 if counts["failed"] else 0


# Exiting here keeps the count the last line (Blender would print "Blender quit" after it).
sys.exit(main())
