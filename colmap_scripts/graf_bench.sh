#!/usr/bin/env bash
# graf1 -> graf3 (strong viewpoint change, ground-truth homography H13 mapping graf1
# pixels to graf3 pixels): the fraction of verified matches within 3 px of the
# homography, for tiepoint and for COLMAP 3.8 SIFT on the same two images.
#   tiepoint: tiepoint match --tracks none (defaults otherwise)
#   SIFT:     colmap feature_extractor --SiftExtraction.use_gpu 0
#             colmap exhaustive_matcher --SiftMatching.use_gpu 0
# Verified matches are the two_view_geometries inliers (raw `matches` are reported
# too). Pixel conventions: COLMAP keypoints have the first pixel's centre at (0.5, 0.5);
# the Oxford/OpenCV homography has it at (0, 0). Each keypoint is moved by -0.5 before
# H13 is applied and the error is |H13(x1) - x2| in graf3 pixels.
#
# Usage: colmap_scripts/graf_bench.sh WORKSPACE [GRAF]
#   WORKSPACE  output folder, created; refuses to run if it holds tiepoint.db or sift.db
#   GRAF       default ../shared/data/graf beside the repository (graf1.png, graf3.png,
#              H1to3p.xml)
# Environment: TIEPOINT_BIN (default target/release/tiepoint), COLMAP (default colmap),
# extra match options in TIEPOINT_MATCH_ARGS, the threshold in GRAF_THRESHOLD_PX (3).
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [GRAF]" >&2
    exit 2
fi
workspace=$1
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
data=${2:-$script_dir/../../shared/data/graf}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
threshold=${GRAF_THRESHOLD_PX:-3}
export QT_QPA_PLATFORM=offscreen
for f in graf1.png graf3.png H1to3p.xml; do
    if [[ ! -e $data/$f ]]; then
        echo "error: $data/$f is missing" >&2
        exit 2
    fi
done
if [[ -e $workspace/tiepoint.db || -e $workspace/sift.db ]]; then
    echo "error: $workspace already holds a database; choose another WORKSPACE" >&2
    exit 2
fi
mkdir -p "$workspace/images"
cp "$data/graf1.png" "$data/graf3.png" "$workspace/images/"

seconds() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

start=$(date +%s.%N)
# shellcheck disable=SC2086
"$tiepoint_bin" match --database_path "$workspace/tiepoint.db" \
    --image_path "$workspace/images" --tracks none ${TIEPOINT_MATCH_ARGS:-} \
    2>"$workspace/tiepoint.log" || { echo "error: tiepoint match failed; see $workspace/tiepoint.log" >&2; exit 2; }
tiepoint_s=$(seconds "$start" "$(date +%s.%N)")

start=$(date +%s.%N)
"$colmap_bin" feature_extractor --database_path "$workspace/sift.db" \
    --image_path "$workspace/images" --SiftExtraction.use_gpu 0 >"$workspace/sift.log" 2>&1
"$colmap_bin" exhaustive_matcher --database_path "$workspace/sift.db" \
    --SiftMatching.use_gpu 0 >>"$workspace/sift.log" 2>&1
sift_s=$(seconds "$start" "$(date +%s.%N)")

python3 - "$data/H1to3p.xml" "$threshold" "$workspace/tiepoint.db" "tiepoint ($tiepoint_s s)" \
    "$workspace/sift.db" "COLMAP SIFT ($sift_s s)" <<'EOF'
import re
import sqlite3
import struct
import sys

xml, threshold = sys.argv[1], float(sys.argv[2])
text = open(xml).read()
node = re.search(r"<H13[^>]*>.*?<data>(.*?)</data>", text, re.S)
if node is None:
    sys.exit(f"error: no H13 in {xml}")
h = [float(v) for v in node.group(1).split()]
if len(h) != 9:
    sys.exit(f"error: H13 in {xml} has {len(h)} values")


def project(x, y):
    w = h[6] * x + h[7] * y + h[8]
    return (h[0] * x + h[1] * y + h[2]) / w, (h[3] * x + h[4] * y + h[5]) / w


def keypoints(db, image_id):
    rows, cols, data = db.execute(
        "SELECT rows, cols, data FROM keypoints WHERE image_id = ?", (image_id,)
    ).fetchone()
    values = struct.unpack(f"<{rows * cols}f", data)
    return [(values[i * cols], values[i * cols + 1]) for i in range(rows)]


def pairs(db, table, id1, id2):
    a, b = min(id1, id2), max(id1, id2)
    row = db.execute(
        f"SELECT rows, data FROM {table} WHERE pair_id = ?", (2147483647 * a + b,)
    ).fetchone()
    if row is None or row[0] == 0 or row[1] is None:
        return []
    rows, data = row
    values = struct.unpack(f"<{rows * 2}I", data)
    out = [(values[2 * i], values[2 * i + 1]) for i in range(rows)]
    # Columns are (smaller id, larger id): put graf1's index first.
    return out if id1 < id2 else [(j, i) for i, j in out]


for path, label in zip(sys.argv[3::2], sys.argv[4::2]):
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    ids = dict(db.execute("SELECT name, image_id FROM images"))
    id1, id3 = ids["graf1.png"], ids["graf3.png"]
    k1, k3 = keypoints(db, id1), keypoints(db, id3)
    for table in ("two_view_geometries", "matches"):
        matches = pairs(db, table, id1, id3)
        errors = []
        for i, j in matches:
            # COLMAP pixels (first centre 0.5) to the homography's (first centre 0).
            x1, y1 = k1[i][0] - 0.5, k1[i][1] - 0.5
            x3, y3 = k3[j][0] - 0.5, k3[j][1] - 0.5
            px, py = project(x1, y1)
            errors.append(((px - x3) ** 2 + (py - y3) ** 2) ** 0.5)
        good = sum(e < threshold for e in errors)
        errors.sort()
        median = errors[len(errors) // 2] if errors else float("nan")
        kind = "verified" if table == "two_view_geometries" else "raw"
        share = good / len(errors) if errors else 0.0
        print(
            f"{label}: {kind} matches {len(errors)}, within {threshold:g} px {good} "
            f"({share:.3f}), median error {median:.2f} px"
        )
EOF
