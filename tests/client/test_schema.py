#!/usr/bin/env python3
"""docs/scene.schema.json and brdfctl's scene loader agree: the schema is a
valid draft 2020-12 schema; scenes the schema accepts load (brdfctl gets as
far as connecting: exit 3 with no daemon), scenes it rejects are rejected by
brdfctl too (exit 4). The bundled demo scene validates. Exit 77 (SKIP) when
the jsonschema module (Debian python3-jsonschema) is missing.

usage: test_schema.py BRDFCTL SOURCE_ROOT"""

import json
import os
import shutil
import subprocess
import sys

try:
    import jsonschema
except ImportError:
    print("SKIP: python3-jsonschema not installed")
    sys.exit(77)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import check, finish, temp_dir, write  # noqa: E402

BRDFCTL, SRC = os.path.abspath(sys.argv[1]), sys.argv[2]
schema = json.load(open(os.path.join(SRC, "docs", "scene.schema.json")))
jsonschema.Draft202012Validator.check_schema(schema)
validator = jsonschema.Draft202012Validator(schema)
tmp = temp_dir()
shutil.copy(os.path.join(SRC, "client", "demo", "femur.off"), tmp)
shutil.copy(os.path.join(SRC, "tests", "client", "volumes", "liver-labels.nii.gz"), tmp)
write(os.path.join(tmp, "liver.ctbl"), "85 vessel 200 40 40 255\n127 tumour 240 200 60 255\n255 liver 150 90 70 255\n")

GOOD = [
    {"spheres": [{}]},
    {"version": 1.2, "spheres": [{}], "camera": {"eye": [0, 0, 5]},
     "views": [{"name": "front"}, {"name": "side_2.x", "camera": {"eye": [5, 0, 0], "fov": 30}, "model": "blinn"}]},
    {"version": 1.2, "spheres": [{}], "clip": {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
     "views": [{"name": "scene-clip"}, {"name": "unclipped", "clip": {}},
               {"name": "own", "clip": {"planes": [{"point": [0, 0, 0], "normal": [1, 0, 0], "materials": [0]}],
                                        "box": {"min": [-1, -1, -1], "max": [1, 1, 1]}}}]},
    {"$schema": "scene.schema.json", "comment": "annotations are allowed", "meshes": [{"path": "femur.off"}]},
    {"version": 1.2, "meshes": [{"path": "femur.off", "vertex_colors": False}]},
    {"version": 1, "description": "everything said",
     "materials": [{"name": "bone", "model": "blinn-ndf", "n": 200, "kd": [0.5, 0.45, 0.4], "ks": 0.3, "ka": 0}],
     "meshes": [{"path": "femur.off", "material": "bone", "center": True, "fit": 2, "scale": [1, 1, 1.5],
                 "rotate": [{"axis": [1, 0, 0], "degrees": -90}, {"axis": [0, 1, 0], "degrees": 30}],
                 "translate": [0, 0.1, 0], "smooth": True}],
     "spheres": [{"center": [1, 0, 0], "radius": 0.25, "material": 0}],
     "camera": {"eye": [0, 1, 4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 35, "width": 320, "height": 200},
     "lights": [{"type": "point", "position": [2, 3, 4], "intensity": [10, 10, 9]},
                {"type": "directional", "direction": [0, -1, -1], "intensity": 2}],
     "ambient": 0.05,
     "integrator": {"name": "path", "spp": 8, "max_depth": 3, "seed": 7},
     "shading": {"evaluator": "cs16", "normalization": "exact"},
     "output": {"exr": "out.exr", "png": "out.png", "layers": ["beauty", "specular"], "format": "float",
                "compression": "piz"},
     "time_budget_ms": 60000},
    {"spheres": [{}], "lights": [
        {"position": [0, 0, 1], "shadows": False},
        {"type": "spot", "position": [0, 2, 0], "direction": [0, -1, 0], "inner_deg": 10, "outer_deg": 25,
         "intensity": [5, 5, 4], "shadows": True},
        {"type": "spot", "position": [0, 2, 0], "direction": [0, -1, 0], "outer_deg": 0},
        {"type": "rect", "corner": [-1, 3, -1], "u": [2, 0, 0], "v": [0, 0, 2], "radiance": 2},
        {"type": "rect", "corner": [-1, 3, -1], "u": [2, 0, 0], "v": [0, 0, 2], "intensity": [1, 1, 1]},
        {"type": "environment", "radiance": [0.1, 0.2, 0.3], "shadows": False},
        {"type": "environment"},
        {"type": "directional", "direction": [0, -1, 0], "shadows": False, "comment": "sun"}]},
    # The documented limits themselves are allowed.
    {"spheres": [{"center": [1e7, -1e7, 0], "radius": 1}], "camera": {"fov": 179},
     "integrator": {"seed": 9223372036854775807}},
]
BAD = [
    {"version": 1.1, "spheres": [{}]},
    {"spheres": [{}], "views": []},
    {"spheres": [{}], "views": [{"camera": {"eye": [0, 0, 5]}}]},
    {"spheres": [{}], "views": [{"name": "a/b"}]},
    {"spheres": [{}], "views": [{"name": "x", "clip": {"plane": []}}]},
    {"spheres": [{}], "views": [{"name": "x", "clip": {"planes": [{"point": [0, 0, 0]}]}}]},
    {},
    {"spheres": []},
    {"spheres": [{}], "camrea": {}},
    {"spheres": [{"radius": 0}]},
    {"spheres": [{"radius": "1"}]},
    {"spheres": [{"center": [0, 0]}]},
    {"spheres": [{}], "materials": [{"n": 0}]},
    {"spheres": [{}], "materials": [{"kd": -1}]},
    {"spheres": [{}], "materials": [{"shininess": 3}]},
    {"spheres": [{}], "materials": [{"ka": 0.1}]},
    {"spheres": [{}], "materials": [{"ka": [0, 0.2, 0]}]},
    {"spheres": [{}], "camera": {"fov": 200}},
    {"spheres": [{}], "camera": {"width": 0}},
    {"spheres": [{}], "camera": {"width": 1.5}},
    {"spheres": [{}], "lights": [{"type": "point"}]},
    {"spheres": [{}], "lights": [{"type": "directional", "position": [0, 0, 0]}]},
    {"spheres": [{}], "lights": [{"type": "area", "position": [0, 0, 0]}]},
    {"spheres": [{}], "lights": [{"type": "spot", "position": [0, 0, 0], "direction": [0, 0, -1]}]},
    {"spheres": [{}], "lights": [{"type": "spot", "position": [0, 0, 0], "direction": [0, 0, -1], "outer_deg": 90}]},
    {"spheres": [{}], "lights": [{"type": "spot", "position": [0, 0, 0], "direction": [0, 0, -1], "outer_deg": 30,
                                  "inner_deg": -5}]},
    {"spheres": [{}], "lights": [{"type": "spot", "direction": [0, 0, -1], "outer_deg": 30}]},
    {"spheres": [{}], "lights": [{"type": "rect", "corner": [0, 0, 0], "u": [1, 0, 0]}]},
    {"spheres": [{}], "lights": [{"type": "rect", "corner": [0, 0, 0], "u": [1, 0, 0], "v": [0, 1, 0],
                                  "radiance": 1, "intensity": 1}]},
    {"spheres": [{}], "lights": [{"type": "rect", "corner": [0, 0, 0], "u": [1, 0, 0], "v": [0, 1, 0],
                                  "position": [0, 0, 0]}]},
    {"spheres": [{}], "lights": [{"type": "environment", "radiance": -1}]},
    {"spheres": [{}], "lights": [{"type": "environment", "direction": [0, 0, 1]}]},
    {"spheres": [{}], "lights": [{"position": [0, 0, 1], "inner_deg": 5}]},
    {"spheres": [{}], "lights": [{"position": [0, 0, 1], "shadows": "no"}]},
    {"spheres": [{}], "integrator": {"spp": 0}},
    {"spheres": [{}], "output": {"format": "int8"}},
    {"spheres": [{}], "output": {"exr": ""}},
    {"spheres": [{}], "version": 2},
    {"meshes": [{}]},
    {"meshes": [{"path": "femur.off", "fit": -1}]},
    {"meshes": [{"path": "femur.off", "rotate": {"degrees": 720}}]},
    {"meshes": [{"path": "femur.off", "center": "yes"}]},
    # Issue 13.12/13.13: the daemon's rules (proto/validate.h) and strict types.
    {"spheres": [{"center": [2e7, 0, 0]}]},
    {"spheres": [{"radius": 1.5e7}]},
    {"spheres": [{}], "integrator": {"seed": 9223372036854775808}},
    {"meshes": [{"path": "femur.off", "smooth": 1}]},
    {"meshes": [{"path": "femur.off", "smooth": None}]},
    # Format v1.2 (issue 15.4): vertex_colors is a boolean.
    {"meshes": [{"path": "femur.off", "vertex_colors": 1}]},
    {"meshes": [{"path": "femur.off", "vertex_colors": "yes"}]},
]

# Format v1.2: volumes (brdfctl built with -Dvolumes; docs/scene-format.md).
VOLUME_GOOD = [
    {"version": 1.2, "volumes": [{"path": "liver-labels.nii.gz"}]},
    {"version": 1.2, "materials": [{"name": "red", "kd": [0.6, 0.1, 0.1]}],
     "volumes": [{"path": "liver-labels.nii.gz", "colors": "liver.ctbl", "smooth": 0, "target_triangles": 500,
                  "space": "RAS", "labels": ["liver", 127, {"label": 85, "material": "red"}]}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "threshold": 200, "material": 0}]},
]
VOLUME_BAD = [
    {"volumes": []},
    {"volumes": [{}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "threshold": 200, "labels": [255]}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "labels": []}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "labels": [0]}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "smooth": -1}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "space": "LAS"}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "labels": [{"material": 0}]}]},
    {"volumes": [{"path": "liver-labels.nii.gz", "isovalue": 3}]},
    {"version": 1.1, "volumes": [{"path": "liver-labels.nii.gz"}]},
]

# Names the daemon announces (compressions, models...) are checked by
# brdfctl against the handshake, so without a daemon only the schema can
# judge them (tests/client/test_cli.py checks brdfctl with one).
SCHEMA_ONLY_BAD = [
    {"spheres": [{}], "views": [{"name": "x", "model": "blin"}]},  # names: checked against the daemon's
    {"spheres": [{}], "output": {"compression": "dwaa"}},
]


def brdfctl_exit(doc, name):
    path = write(os.path.join(tmp, name), json.dumps(doc))
    p = subprocess.run([BRDFCTL, "--socket", os.path.join(tmp, "no.sock"), "render", path, "--out",
                        os.path.join(tmp, "x.exr")], capture_output=True, text=True, timeout=120)
    return p.returncode, p.stderr.strip()


for i, doc in enumerate(GOOD):
    errs = [e.message for e in validator.iter_errors(doc)]
    check(not errs, "good[%d] rejected by the schema: %s" % (i, errs))
    rc, err = brdfctl_exit(doc, "good%d.json" % i)
    check(rc == 3, "good[%d]: brdfctl exit %d, expected 3 (loaded, no daemon): %s" % (i, rc, err))

for i, doc in enumerate(BAD):
    check(not validator.is_valid(doc), "bad[%d] accepted by the schema: %s" % (i, json.dumps(doc)))
    rc, err = brdfctl_exit(doc, "bad%d.json" % i)
    check(rc == 4, "bad[%d]: brdfctl exit %d, expected 4: %s (%s)" % (i, rc, json.dumps(doc), err))

# Without VTK (-Dvolumes=disabled) brdfctl says so (exit 4); the schema
# cases still run against the schema.
rc, err = brdfctl_exit(VOLUME_GOOD[0], "probe.json")
volumes_built = "without volume support" not in err
for i, doc in enumerate(VOLUME_GOOD):
    errs = [e.message for e in validator.iter_errors(doc)]
    check(not errs, "volume good[%d] rejected by the schema: %s" % (i, errs))
    if volumes_built:
        rc, err = brdfctl_exit(doc, "vgood%d.json" % i)
        check(rc == 3, "volume good[%d]: brdfctl exit %d, expected 3: %s" % (i, rc, err))
for i, doc in enumerate(VOLUME_BAD):
    check(not validator.is_valid(doc), "volume bad[%d] accepted by the schema: %s" % (i, json.dumps(doc)))
    rc, err = brdfctl_exit(doc, "vbad%d.json" % i)
    check(rc == 4, "volume bad[%d]: brdfctl exit %d, expected 4: %s (%s)" % (i, rc, json.dumps(doc), err))

for i, doc in enumerate(SCHEMA_ONLY_BAD):
    check(not validator.is_valid(doc), "schema-only bad[%d] accepted by the schema: %s" % (i, json.dumps(doc)))

for name in ["femur-six-models.json", "femur-six-views.json", "liver-structures.json"]:
    demo = json.load(open(os.path.join(SRC, "client", "demo", name)))
    errs = [e.message for e in validator.iter_errors(demo)]
    check(not errs, "the demo scene %s does not validate: %s" % (name, errs))

shutil.rmtree(tmp, ignore_errors=True)
finish("test_schema")
