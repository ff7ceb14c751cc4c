#!/bin/sh
# Download the public 2D pose-graph benchmarks into data/posegraph/ (or $1), each from a
# pinned commit and checked against its SHA-256, for
#   cargo bench -p egoradar-optimiser --bench g2o_datasets
# The graphs are not kept in this repository: see data/posegraph/README.md for their sources
# and licences. Needs curl (or wget) and sha256sum.
set -eu
dest=${1:-"$(dirname "$0")/../data/posegraph"}
mkdir -p "$dest"
gh=https://raw.githubusercontent.com
sesync=$gh/david-m-rosen/SE-Sync/9b631b6b82d8aa7d32ab846412ae1c070412b7b6/data
vertigo=$gh/OpenSLAM-org/openslam_vertigo/e57e88cbc1756070f37c6c32f87be947e7a72bb8/datasets
efpno=$gh/AndreaCensi/efpno/b2dc56c8c4b9d41f38b7052be9d3e5f2669ce178/data
intel=$gh/israni/Submapping--Graph-SLAM/0c02a34b0547ebc7560110119c94ae94f8bd858f
# name  sha256  url
list="
M3500 1883593980e602b11bd0ba95799c969e59ee8a6892bdb2a3a48f495459efe9d8 $efpno/input_M3500_original.g2o
M3500a 4d62b94caf49ca3d0dacc62b31d1905a34996dc27f59156a36f90bca467e44c4 $efpno/M3500a.g2o
M3500b bbdd9c74c42d20bd32ae29844ab75e43735af200e9ccbce3f51dac679dd4c63b $efpno/M3500b.g2o
M3500c ad874026c14813924fcd13131e0c06805c8bb4c4447729ed2057e46eb91d57a5 $efpno/M3500c.g2o
manhattan 6ae8d30971720c1af24a00c4b2dd5c5ddafbbbe488bfc771145c47decbffb248 $sesync/manhattan.g2o
intel 8c8ba0de3b9301d88b3875a04df4609ccb86293076b44e66a552b544e56e5a98 $intel/input_INTEL_g2o.g2o
MIT e5922be0d0689c7a5bc04c58adf3a8e697e240bdd7691cc4218470eaf92956eb $sesync/MIT.g2o
CSAIL 66d99ac857a9849d814d214a9ebd0d4876d5d40f0a37be9330c1ff6e6e9daaa6 $sesync/CSAIL.g2o
ring 786a004adc98e7a530d3ba3c11200f7d8ba6cad6ca59929d64e1cbbf164d49aa $vertigo/ring/originalDataset/ring.g2o
ringCity 059b6def507e46b86c236b18cae00f3308063258c378feca42540b703a218ebd $vertigo/ringCity/originalDataset/ringCity.g2o
city10000 df5988994339e990be198a36e7f640e31a5a1b26df3ed400363fafc49d5ca630 $vertigo/city10000/originalDataset/city10000.g2o
ais2klinik e388ebd8523987c1004082d7eaeb5e6fb640b773d05ccebeef1ce1e8df64e1e7 $sesync/ais2klinik.g2o
kitti_00 8a9807f604852a44254910100917918def94d7357748c633e1fd7ce73dd17468 $sesync/kitti_00.g2o
"
fetch() {
    if command -v curl >/dev/null 2>&1; then curl -fsSL -o "$2" "$1"; else wget -q -O "$2" "$1"; fi
}
failed=0
while read -r name sum url; do
    [ -n "$name" ] || continue
    out="$dest/$name.g2o"
    if [ -f "$out" ] && echo "$sum  $out" | sha256sum -c --status; then
        echo "$name: present"
        continue
    fi
    if fetch "$url" "$out.part" && echo "$sum  $out.part" | sha256sum -c --status; then
        mv "$out.part" "$out"
        echo "$name: fetched"
    else
        rm -f "$out.part"
        echo "$name: FAILED ($url)" >&2
        failed=1
    fi
done <<LIST
$list
LIST
exit $failed
