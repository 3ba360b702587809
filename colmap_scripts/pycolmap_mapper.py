#!/usr/bin/env python3
"""COLMAP 4's mappers, through pycolmap 4.2.1, on a copy of a COLMAP database.

Usage: PYTHON colmap_scripts/pycolmap_mapper.py {incremental,global}
           --database_path DB --image_path IMAGES --output_path SPARSE
           [--set NAME=VALUE ...]

  incremental  pycolmap.incremental_mapping (COLMAP's incremental mapper)
  global       pycolmap.global_mapping (COLMAP 4's global mapper, from GLOMAP)

PYTHON is a python with pycolmap 4.2.1 (colmap_scripts/pycolmap_venv.sh prints one).
COLMAP 4 upgrades the schema of every database it opens, so the mapper reads a copy
(in a temporary folder beside SPARSE, deleted afterwards): DB itself is only read. The models go to SPARSE/0, SPARSE/1, ... (COLMAP's binary
format; SPARSE is created and must be empty). Then one line per model: registered
images and 3D points, and the mapper's wall time.

Options set to match colmap_scripts/pipeline.sh's `colmap mapper` (COLMAP 3.8):
  both         min_num_matches = 15
  incremental  triangulation.ignore_two_view_tracks = True (tri_ignore_two_view_tracks 1),
               ba_refine_principal_point = False, extract_colors = False
  global       mapper.retriangulation.ignore_two_view_tracks = True,
               mapper.bundle_adjustment.refine_principal_point = False
               (the global mapper has no switch for the colour pass)
--set NAME=VALUE changes any other option of IncrementalPipelineOptions or
GlobalPipelineOptions (dotted names, e.g. --set mapper.init_min_num_inliers=50,
--set random_seed=0); VALUE is a Python literal (True, 15, 0.5) or else a string.

Exit codes: 0 done; 2 failed (bad input, named); 3 the mapper built no model.
"""
import argparse
import ast
import os
import shutil
import sqlite3
import sys
import tempfile
import time

DEFAULTS = {
    "incremental": {
        "min_num_matches": 15,
        "triangulation.ignore_two_view_tracks": True,
        "ba_refine_principal_point": False,
        "extract_colors": False,
    },
    "global": {
        "min_num_matches": 15,
        "mapper.retriangulation.ignore_two_view_tracks": True,
        "mapper.bundle_adjustment.refine_principal_point": False,
    },
}


def fail(message, code=2):
    print(f"pycolmap_mapper.py: {message}", file=sys.stderr)
    sys.exit(code)


def set_option(options, name, value):
    *parents, last = name.split(".")
    target = options
    for part in parents:
        if not hasattr(target, part):
            fail(f"--set {name}: no option group '{part}' in {type(target).__name__}")
        target = getattr(target, part)
    if not hasattr(target, last):
        fail(f"--set {name}: no option '{last}' in {type(target).__name__}")
    try:
        setattr(target, last, value)
    except (TypeError, ValueError) as e:
        fail(f"--set {name}={value!r}: {e}")


def parse_value(text):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def copy_database(source, target):
    """A copy of `source` that leaves it as it was: the file itself when no write-ahead
    log is beside it (a closed database), else SQLite's online backup, read-only."""
    try:
        src = sqlite3.connect(f"file:{source}?mode=ro", uri=True) if os.path.exists(
            source + "-wal"
        ) else None
        check = src or sqlite3.connect(f"file:{source}?mode=ro&immutable=1", uri=True)
        try:
            tables = {r[0] for r in check.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            if src is None:
                check.close()
        missing = {"cameras", "images", "keypoints", "matches", "two_view_geometries"} - tables
        if missing:
            fail(f"{source} is not a COLMAP database (no table {', '.join(sorted(missing))})")
        if "frame_data" in tables:
            # A 3.12+ database: COLMAP 4 upgrades a 3.8 one with a frame per image, but
            # here an image without one (e.g. added by tiepoint) stops its mappers.
            check = src or sqlite3.connect(f"file:{source}?mode=ro&immutable=1", uri=True)
            try:
                frameless = [r[0] for r in check.execute(
                    "SELECT name FROM images WHERE image_id NOT IN "
                    "(SELECT data_id FROM frame_data WHERE sensor_type = 0) ORDER BY name")]
            finally:
                if src is None:
                    check.close()
            if frameless:
                shown = ", ".join(frameless[:5]) + (f" and {len(frameless) - 5} more" if len(frameless) > 5 else "")
                fail(f"{source}: {len(frameless)} images have no frame, which COLMAP 4's mappers "
                     f"need: {shown} (import every image with COLMAP 4 first, e.g. "
                     f"pycolmap.import_images, then run tiepoint match)")
        if src is None:
            shutil.copyfile(source, target)
        else:
            dst = sqlite3.connect(target)
            src.backup(dst)
            dst.close()
            src.close()
    except sqlite3.DatabaseError as e:
        fail(f"{source}: cannot read it as a SQLite database: {e}")


def main():
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        usage=__doc__.split("\n\n")[1],
    )
    parser.add_argument("mapper", choices=["incremental", "global"])
    parser.add_argument("--database_path", required=True)
    parser.add_argument("--image_path", required=True)
    parser.add_argument("--output_path", required=True)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        return 0
    args = parser.parse_args()

    import pycolmap

    if pycolmap.__version__ != "4.2.1":
        fail(f"pycolmap {pycolmap.__version__} found; this script is for 4.2.1")
    if not os.path.isfile(args.database_path):
        fail(f"database {args.database_path} does not exist")
    if not os.path.isdir(args.image_path):
        fail(f"image folder {args.image_path} does not exist")
    if os.path.exists(args.output_path) and (
        not os.path.isdir(args.output_path) or os.listdir(args.output_path)
    ):
        fail(f"{args.output_path} exists and is not an empty folder (nothing was changed)")

    if args.mapper == "incremental":
        options = pycolmap.IncrementalPipelineOptions()
    else:
        options = pycolmap.GlobalPipelineOptions()
    for name, value in DEFAULTS[args.mapper].items():
        set_option(options, name, value)
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or not name:
            fail(f"--set {item}: expected NAME=VALUE")
        set_option(options, name, parse_value(value))

    output = os.path.abspath(args.output_path)
    if not os.path.isdir(os.path.dirname(output)):
        fail(f"the folder of {args.output_path} does not exist")
    with tempfile.TemporaryDirectory(prefix=".pycolmap-db-", dir=os.path.dirname(output)) as tmp:
        copy = os.path.join(tmp, "database.db")
        copy_database(args.database_path, copy)
        os.makedirs(output, exist_ok=True)
        start = time.monotonic()
        try:
            if args.mapper == "incremental":
                models = pycolmap.incremental_mapping(copy, args.image_path, output, options)
            else:
                models = pycolmap.global_mapping(copy, args.image_path, output, options)
        except Exception as e:  # pycolmap reports COLMAP's failed checks as exceptions
            fail(f"pycolmap.{args.mapper}_mapping on a copy of {args.database_path} failed: {e}")
        seconds = time.monotonic() - start
    for index in sorted(models):
        model = models[index]
        print(
            f"model {index}: {model.num_reg_images()} registered images, "
            f"{model.num_points3D()} 3D points"
        )
    print(f"pycolmap {args.mapper} mapper: {seconds:.1f} s")
    if not models:
        fail("the mapper built no model", 3)
    return 0


if __name__ == "__main__":
    sys.exit(main())
