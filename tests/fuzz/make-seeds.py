#!/usr/bin/env python3
"""Writes the committed seed corpus of the fuzz harnesses (tests/fuzz/corpus/).

Standard library only: the protobuf messages of proto/brdfd.proto are
encoded by hand below (field numbers from that file), so the seeds do not
depend on the code under test. Rerun after a schema change:
    python3 tests/fuzz/make-seeds.py
"""
import base64
import os
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


# ---- protobuf wire format -------------------------------------------------
def varint(v):
    v &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def key(num, wt):
    return varint(num << 3 | wt)


def f_uint(num, v):
    return key(num, 0) + varint(v)


def f_double(num, v):
    return key(num, 1) + struct.pack('<d', v)


def f_bytes(num, b):
    if isinstance(b, str):
        b = b.encode()
    return key(num, 2) + varint(len(b)) + b


def f_floats(num, vals):
    return f_bytes(num, b''.join(struct.pack('<f', x) for x in vals))


def f_uints(num, vals):
    return f_bytes(num, b''.join(varint(x) for x in vals))


def vec3(num, x, y, z):
    return f_bytes(num, f_double(1, x) + f_double(2, y) + f_double(3, z))


def color(num, r, g, b):
    return vec3(num, r, g, b)


def env(rid, body_num, body):
    return f_uint(1, rid) + f_bytes(body_num, body)


def frame(payload):
    return struct.pack('>I', len(payload)) + payload


HELLO = frame(env(1, 10, f_uint(1, 1) + f_bytes(2, 'fuzz')))
TRI_POS = [0, 0, 0, 1, 0, 0, 0, 1, 0]
TRI_NRM = [0, 0, 1] * 3


def material(model='phong', n=32.0):
    return f_bytes(3, f_bytes(1, model) + f_double(2, n) + color(3, .5, .5, .5) +
                   color(4, .3, .3, .3))


def camera(w=16, h=12):
    return f_bytes(5, vec3(1, 0, 0, 3) + vec3(2, 0, 0, 0) + vec3(3, 0, 1, 0) +
                   f_double(4, 40) + f_uint(5, w) + f_uint(6, h))


def light():
    return f_bytes(4, f_uint(1, 1) + vec3(2, 2, 2, 2) + color(4, 5, 5, 5))


def integrator(name='direct', spp=1):
    return f_bytes(6, f_bytes(1, name) + f_uint(2, spp) + f_uint(3, 2) + f_uint(4, 7))


def inline_tri():
    mesh = f_floats(1, TRI_POS) + f_floats(2, TRI_NRM) + f_uints(3, [0, 1, 2])
    sphere = vec3(1, 0, 0, -1) + f_double(2, 0.5)
    return f_bytes(2, f_bytes(1, mesh) + f_bytes(2, sphere))


def render_body(scene, extra=b''):
    return (scene + material() + light() + camera() + integrator() +
            f_bytes(7, f_bytes(1, 'exact') + f_bytes(2, 'analytic')) +
            f_bytes(8, f_bytes(1, 'rgb') + f_bytes(1, 'depth') + f_uint(2, 1) + f_bytes(3, 'zip')) +
            color(9, .1, .1, .1) + f_uint(10, 5000) + extra)


def upload(rid, verts, idx, normals=None, spheres=b'', expected=None):
    hdr = f_uint(1, len(verts) // 3) + f_uint(2, len(idx) // 3) + f_uint(4, 0)
    if normals:
        hdr += f_uint(3, 1)
    begin = f_bytes(1, hdr) + spheres
    if expected:
        begin += f_bytes(3, expected)
    out = frame(env(rid, 11, begin))
    # positions in two chunks, so offsets are exercised
    half = (len(verts) // 6) * 3
    out += frame(env(rid, 12, f_uint(1, 0) + f_uint(2, 1) + f_uint(3, 0) + f_floats(4, verts[:half])))
    out += frame(env(rid, 12, f_uint(1, 0) + f_uint(2, 1) + f_uint(3, half) + f_floats(4, verts[half:])))
    if normals:
        out += frame(env(rid, 12, f_uint(1, 0) + f_uint(2, 2) + f_floats(4, normals)))
    out += frame(env(rid, 12, f_uint(1, 0) + f_uint(2, 3) + f_uints(5, idx)))
    out += frame(env(rid, 13, b''))
    return out


def request_seeds():
    sid = 'ab' * 32
    cube_v = [x for i in range(8) for x in ((i & 1), (i >> 1 & 1), (i >> 2 & 1))]
    cube_i = [0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5, 0, 4, 5, 0, 5, 1,
              2, 3, 7, 2, 7, 6, 0, 2, 6, 0, 6, 4, 1, 5, 7, 1, 7, 3]
    nan = float('nan')
    return {
        'hello': HELLO,
        'hello-bad-version': frame(env(1, 10, f_uint(1, 2))),
        'before-hello': frame(env(3, 17, b'')) + HELLO,
        'stats-health': HELLO + frame(env(2, 17, b'')) + frame(env(3, 18, b'')),
        'empty-envelope': HELLO + frame(b''),
        'garbage-payload': HELLO + frame(b'\xff\xff\xff\xff\x0f'),
        'too-large': HELLO + struct.pack('>I', 0x7fffffff) + b'xxxx',
        'upload-tri': HELLO + upload(5, TRI_POS, [0, 1, 2]),
        'upload-tri-normals': HELLO + upload(6, TRI_POS, [0, 1, 2], normals=TRI_NRM),
        'upload-cube': HELLO + upload(7, cube_v, cube_i),
        'upload-spheres': HELLO + upload(8, TRI_POS, [0, 1, 2],
                                          spheres=f_bytes(2, vec3(1, 0, 0, 0) + f_double(2, 1) + f_uint(3, 0))),
        'upload-expected-id': HELLO + upload(9, TRI_POS, [0, 1, 2], expected=sid),
        'upload-bad-index': HELLO + upload(10, TRI_POS, [0, 1, 3]),
        'upload-nan': HELLO + upload(11, [nan] + TRI_POS[1:], [0, 1, 2]),
        'upload-chunk-no-begin': HELLO + frame(env(12, 12, f_uint(2, 1) + f_floats(4, TRI_POS))),
        'render-inline': HELLO + frame(env(20, 14, render_body(inline_tri()))),
        'render-scene-id': HELLO + frame(env(21, 14, render_body(f_bytes(1, sid), f_uint(11, 1)))),
        'render-path': HELLO + frame(env(22, 14, inline_tri() + material('blinn', 100) + camera(8, 8) +
                                         integrator('path', 4))),
        'compare': HELLO + frame(env(23, 16, f_bytes(1, render_body(inline_tri())) +
                                     f_bytes(2, f_bytes(1, 'exact')) + f_bytes(3, f_bytes(1, 'cs16')))),
        'cancel-drop': HELLO + frame(env(24, 15, f_uint(1, 20))) + frame(env(25, 19, f_bytes(1, sid))),
        'upload-cancel': HELLO + frame(env(26, 11, f_bytes(1, f_uint(1, 3) + f_uint(2, 1)))) +
                         frame(env(27, 15, f_uint(1, 26))),
    }


# ---- Modbus TCP -------------------------------------------------------------
def mb_adu(tid, unit, pdu):
    return struct.pack('>HHHB', tid, 0, len(pdu) + 1, unit) + pdu


def modbus_seeds():
    stats = struct.pack('>QQQ', 1, 3600, 123456789)
    read = lambda tid, a, n, unit=1: mb_adu(tid, unit, struct.pack('>BHH', 4, a, n))
    return {
        'read-all': stats + read(1, 0, 27),
        'read-each': stats + b''.join(read(i, i, 1) for i in range(27)),
        'read-unit0-255': stats + read(1, 0, 5, 0) + read(2, 3, 5, 255),
        'exceptions': stats + read(1, 20, 10) + read(2, 0, 0) + read(3, 0, 126) +
                      mb_adu(4, 1, struct.pack('>BHH', 3, 0, 1)) +
                      mb_adu(5, 1, struct.pack('>BHH', 6, 0, 1)) + read(6, 0, 1, 7),
        'bad-length': stats + mb_adu(1, 1, b'\x04\x00\x00\x00\x01\x00'),
        'bad-protocol': stats + struct.pack('>HHHB', 1, 1, 6, 1) + b'\x04\x00\x00\x00\x01',
        'half-frame': stats + read(1, 0, 1)[:9],
        'saturating': struct.pack('>QQQ', 0xffffffffffffffff, 1 << 40, 1 << 63) + read(1, 0, 27),
    }


# ---- meshes -----------------------------------------------------------------
EXTS = ['stl', 'obj', 'ply', 'off', 'gltf', 'glb']


def mesh_input(ext, text):
    return bytes([EXTS.index(ext)]) + (text.encode() if isinstance(text, str) else text)


def binary_stl(tris):
    out = b'\0' * 80 + struct.pack('<I', len(tris))
    for t in tris:
        out += struct.pack('<3f', 0, 0, 1)
        for v in t:
            out += struct.pack('<3f', *v)
        out += b'\0\0'
    return out


def mesh_seeds():
    tri = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    stl_ascii = ('solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n'
                 'vertex 0 1 0\nendloop\nendfacet\nendsolid t\n')
    ply = ('ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n'
           'property float z\nelement face 1\nproperty list uchar int vertex_indices\n'
           'end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n')
    gltf = ('{"asset":{"version":"2.0"},"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],'
            '"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],'
            '"buffers":[{"byteLength":36,"uri":"data:application/octet-stream;base64,'
            + base64.b64encode(struct.pack('<9f', 0, 0, 0, 1, 0, 0, 0, 1, 0)).decode() + '"}],'
            '"bufferViews":[{"buffer":0,"byteLength":36}],'
            '"accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3",'
            '"min":[0,0,0],"max":[1,1,0]}]}')
    return {
        'stl-ascii': mesh_input('stl', stl_ascii),
        'stl-binary': mesh_input('stl', binary_stl([tri, [(1, 0, 0), (1, 1, 0), (0, 1, 0)]])),
        'stl-binary-wrong-count': mesh_input('stl', binary_stl([tri])[:84 - 4] + struct.pack('<I', 1000) +
                                             binary_stl([tri])[84:]),
        'obj-tri': mesh_input('obj', 'v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n'),
        'obj-quad': mesh_input('obj', 'v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n'),
        'obj-bad-index': mesh_input('obj', 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n'),
        'obj-nan': mesh_input('obj', 'v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'),
        'obj-lines-points': mesh_input('obj', 'v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\np 3\n'),
        'ply-ascii': mesh_input('ply', ply),
        'off-tri': mesh_input('off', 'OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n'),
        'off-degenerate': mesh_input('off', 'OFF\n3 1 0\n0 0 0\n0 0 0\n0 0 0\n3 0 1 2\n'),
        'off-truncated': mesh_input('off', 'OFF\n30 10 0\n0 0 0\n1 0'),
        'gltf-tri': mesh_input('gltf', gltf),
        'empty-obj': mesh_input('obj', ''),
    }


# ---- scene files ------------------------------------------------------------
def scene_seeds():
    base = ('{"version":1,"materials":[{"name":"m","model":"phong","n":32,"kd":[0.5,0.5,0.5],'
            '"ks":0.3}],%s,"camera":{"eye":[0,0,3],"look_at":[0,0,0],"up":[0,1,0],"fov":40,'
            '"width":32,"height":24},"lights":[{"type":"point","position":[2,2,2],'
            '"intensity":[5,5,5]}],"integrator":{"name":"direct","spp":2},'
            '"shading":{"evaluator":"exact","normalization":"analytic"},'
            '"output":{"layers":["rgb","depth"],"format":"half","compression":"zip"}}')
    return {
        'spheres': base % '"spheres":[{"center":[0,0,0],"radius":1,"material":"m"}]',
        'mesh-obj': base % ('"meshes":[{"path":"tri.obj","material":"m","center":true,"fit":1,'
                            '"rotate":{"axis":[1,0,0],"degrees":-90},"translate":[0,0.1,0]}]'),
        'mesh-stl': base % '"meshes":[{"path":"quad.stl","smooth":true,"scale":2}]',
        'minimal': '{"version":1,"spheres":[{"center":[0,0,0],"radius":1}]}',
        'auto-camera': ('{"version":1,"meshes":[{"path":"tri.obj"}],'
                        '"lights":[{"type":"directional","direction":[0,-1,0],"intensity":1}]}'),
        'bad-syntax': '{"version":1,"spheres":[{"center":[0,0,0],"radius":1},]}',
        'unknown-key': '{"version":1,"spheres":[{"center":[0,0,0],"radius":1}],"fvo":3}',
        'bad-values': ('{"version":1,"materials":[{"model":"phong","n":-1}],'
                       '"spheres":[{"center":[0,0,0],"radius":0}]}'),
        'missing-mesh': '{"version":1,"meshes":[{"path":"nope.obj"}]}',
        'deep': '[' * 40 + ']' * 40,
    }


def write(target, seeds):
    d = os.path.join(HERE, 'corpus', target)
    os.makedirs(d, exist_ok=True)
    for name, data in seeds.items():
        if isinstance(data, str):
            data = data.encode()
        with open(os.path.join(d, name), 'wb') as f:
            f.write(data)
    print('%s: %d seeds' % (target, len(seeds)))


def main():
    write('request', request_seeds())
    write('modbus', modbus_seeds())
    write('mesh', mesh_seeds())
    write('scene', scene_seeds())
    return 0


if __name__ == '__main__':
    sys.exit(main())
