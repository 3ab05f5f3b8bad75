#!/usr/bin/env bash
# Installs the Debian 12 packages brdfd needs; installs only what is missing.
#   scripts/install-deps.sh          build + run (daemon, client, demo)
#   scripts/install-deps.sh --test   also the test tools (reference readers,
#                                    Modbus client, clang for fuzzing, ...)
set -euo pipefail

build_pkgs=(
  gcc g++ meson ninja-build pkg-config python3   # g++: brdfctl's one DCMTK (C++) file
  libembree-dev libopenexr-dev libmodbus-dev libsystemd-dev
  libprotobuf-c-dev protobuf-c-compiler libjson-c-dev libassimp-dev libpng-dev
  nettle-dev              # SHA-256 of content-addressed scene ids
  libdeflate-dev          # deflate of ZIP/ZIPS EXR chunks, for comparison (daemon/core/exr.c)
  libisal-dev             # Intel ISA-L igzip: the default deflate of ZIP/ZIPS EXR chunks (daemon/core/exr.c)
  zlib1g-dev              # progressive previews: PNG deflated at a fast level (daemon/core/preview.c)
  libmicrohttpd-dev       # the OpenMetrics endpoint (metrics_enabled)
  libcairo2-dev fonts-dejavu-core   # brdfctl's contact sheets: text through cairo (FreeType), DejaVu Sans
  libcgal-demo            # the biomedical meshes of the demo scenes (femur, ...)
  protobuf-compiler python3-protobuf      # the Python client: brdfd_pb2 from proto/brdfd.proto
  python3-numpy python3-openimageio       # its arrays and EXR decoding (docs/python.md)
  libdcmtk-dev libdcmtk17 # DICOM Secondary Capture and C-STORE in brdfctl (DCMTK; libdcmtk17 at run time)
  # brdfctl's volumes (-Dvolumes=auto: NIfTI/NRRD/DICOM to surfaces). Heavy: on
  # a machine with the packages above, 141 more packages, 84 MB to download,
  # 441 MB installed (it pulls Java, OpenMPI, GDAL, HDF5); the runtime
  # library libvtk9.1 alone is 18 MB / 103 MB. Build with -Dvolumes=disabled
  # to do without (docs/scene-format.md, "Volumes").
  libvtk9-dev
)
test_pkgs=(
  openexr                 # exrheader
  openimageio-tools       # iinfo, idiff
  embree-tools            # Embree's own viewer --benchmark
  mbpoll                  # Modbus TCP client
  prometheus              # promtool check metrics (about 96 MB installed)
  mandoc                  # man page lint (tests/install)
  systemd-container debootstrap   # tests/systemd: the units under a real systemd in nspawn
  systemd                 # systemd-analyze, systemd-socket-activate
  clang libclang-rt-14-dev llvm   # libFuzzer harnesses
  valgrind
  openssh-server openssh-client socat   # the SSH-forwarded socket test (docs/remote.md)
  procps psmisc
  strace                  # tests/client/test_cache.py: a warm render starts no importer process
  python3-jsonschema      # docs/scene.schema.json checked against the loader
  python3-pydicom         # tests/client/test_volumes.py: its sample CT series and reference reader
  python3-matplotlib      # bench/report plots, the Python tutorial's plot
  python3-pytest mypy     # tests/python: the Python client, mypy --strict
  dcmtk dicom3tools python3-pydicom   # DICOM output checked by dcmdump, dciodvfy, pydicom
  orthanc                 # a real PACS for the C-STORE test (tests/client/test_pacs.py)
  slurm-wlm munge         # tests/slurm: brdfctl batch --slurm on a real slurmctld + slurmd (#17)
)

pkgs=("${build_pkgs[@]}")
[ "${1:-}" = "--test" ] && pkgs+=("${test_pkgs[@]}")

missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0

sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"
echo "install-deps: installing ${missing[*]}" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
