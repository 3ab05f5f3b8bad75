#!/usr/bin/env python3
"""proto/MODBUS.md's register table agrees with enum modbus_register in
daemon/health/modbus.h: every register documented at its address, with the
1-based mbpoll reference = address + 1, the sizes adding up without gaps or
overlaps, and MODBUS_REG_COUNT matching the table's end.

usage: check_modbus_doc.py MODBUS.md modbus.h"""
import re
import sys


def main(doc_path, header_path):
    header = open(header_path, encoding='utf-8').read()
    doc = open(doc_path, encoding='utf-8').read()
    enum = {m.group(1).lower(): int(m.group(2))
            for m in re.finditer(r'MODBUS_REG_(\w+)\s*=\s*(\d+)', header)}
    count = enum.pop('count')
    rows = [(int(a), int(r), int(n), name) for a, r, n, name in re.findall(
        r'^\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|[^|]+\|\s*(\w+)\s*\|', doc, re.M)]
    errors = []
    if sorted(name for *_, name in rows) != sorted(enum):
        errors.append(f'documented {sorted(n for *_, n in rows)} != header {sorted(enum)}')
    expect = 0
    for addr, ref, n, name in rows:
        if enum.get(name) != addr:
            errors.append(f'{name}: documented at {addr}, header says {enum.get(name)}')
        if ref != addr + 1:
            errors.append(f'{name}: mbpoll reference {ref} != address {addr} + 1')
        if addr != expect:
            errors.append(f'{name}: starts at {addr}, previous register ends at {expect}')
        expect = addr + n
    if expect != count:
        errors.append(f'table ends at {expect}, MODBUS_REG_COUNT = {count}')
    if f'MODBUS_REG_COUNT` = {count}' not in doc:
        errors.append(f'the text does not state MODBUS_REG_COUNT = {count}')
    for e in errors:
        print(e)
    print(f'{len(rows)} registers checked, {len(errors)} error(s)')
    return 1 if errors else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1], sys.argv[2]))
