#!/usr/bin/env python3
"""Holds the direction of dependencies between rodyn's crates (ARCHITECTURE.md).

Reads `cargo metadata` and fails if a crate depends on a rodyn crate it may not use.
"""
import json
import subprocess
import sys

# crate -> rodyn crates it may depend on (normal and dev dependencies alike; see DEV_ONLY).
ALLOWED = {
    "rodyn-geom": set(),
    "rodyn-field": {"rodyn-geom"},
    "rodyn-vision": {"rodyn-geom"},
    "rodyn-io": {"rodyn-geom"},
    "rodyn-eval": {"rodyn-geom", "rodyn-io"},
    "rodyn-synth": {"rodyn-geom", "rodyn-io"},
    "rodyn-slam": {"rodyn-geom", "rodyn-field", "rodyn-vision"},
    "rodyn-run": {"rodyn-geom", "rodyn-io", "rodyn-eval", "rodyn-vision", "rodyn-slam", "rodyn-field"},
    "rodyn-cli": None,  # the binary may use everything
    "rodyn-testdata": set(),  # where tests find ../shared/data; std only
}

# Test-only crates: any crate may list them under [dev-dependencies], none as a normal or build
# dependency (a library must not carry a source-tree path).
DEV_ONLY = {"rodyn-testdata"}

meta = json.loads(subprocess.check_output(["cargo", "metadata", "--format-version", "1", "--no-deps"]))
bad = []
for pkg in meta["packages"]:
    name = pkg["name"]
    if name not in ALLOWED:
        bad.append(f"{name}: not listed in scripts/check-deps.py (add it with its allowed dependencies)")
        continue
    allowed = ALLOWED[name]
    for dep in pkg["dependencies"]:
        d = dep["name"]
        # cargo metadata: "kind" is null for normal dependencies, "dev" or "build" otherwise.
        if d in DEV_ONLY:
            if dep.get("kind") != "dev":
                bad.append(f"{name} may list {d} only under [dev-dependencies]")
            continue
        if allowed is None:
            continue
        if d.startswith("rodyn-") and d not in allowed:
            bad.append(f"{name} must not depend on {d} (allowed: {sorted(allowed) or 'no rodyn crate'})")
if bad:
    print("crate dependency direction violated:\n  " + "\n  ".join(bad))
    sys.exit(1)
print(f"crate dependencies ok ({len(meta['packages'])} crates)")
