#!/bin/bash
# Peak RSS of every stage vs patch size and mesh size on generated ports (issue 9).
set -euo pipefail
B=${B:-target/release}
W=${W:-out/peak-memory}
rm -rf $W; mkdir -p $W
out=${OUT_TSV:-$W.tsv}
echo -e "cell_m\ttriangles\tpatch_px\tpatches\tstage\tpeak_rss_MiB\twall_s" > $out
T() { local st=$1; shift; /usr/bin/time -f "%M %e" -o $W/t "$@" >/dev/null 2>$W/err || { cat $W/err; exit 1; }; read kb s < <(tail -1 $W/t); echo -e "$cell\t$tri\t$ps\t$np\t$st\t$((kb/1024))\t$s" >> $out; }
for cfg in "0.2 256" "0.2 512" "0.2 1024" "0.1 512" "0.05 512"; do
  set -- $cfg; cell=$1; ps=$2; d=$W/c${cell}p${ps}; mkdir -p $d
  [ -f $W/in$cell/port.glb ] || $B/gen-scene --quiet --preset test --cell $cell --out $W/in$cell
  tri=$(python3 -c "import json,struct;b=open('$W/in$cell/port.glb','rb').read();n=struct.unpack('<I',b[12:16])[0];j=json.loads(b[20:20+n]);print(sum(j['accessors'][p['indices']]['count']//3 for m in j['meshes'] for p in m['primitives']))")
  np=0
  T bev-render $B/bev-render --quiet --mesh $W/in$cell/port.glb --out $d/scene --gsd 0.05 --patch-size $ps
  np=$(python3 -c "import json;print(len(json.load(open('$d/scene/manifest.json'))['patches']))")
  sed -i "\$s/\t0\tbev-render/\t$np\tbev-render/" $out
  T segment $B/segment --quiet --scene $d/scene --out $d/masks --ground-window 12
  T inpaint $B/inpaint --quiet --scene $d/scene --masks $d/masks --out $d/inp --step-split 1.5
  T remesh $B/remesh --quiet --mesh $W/in$cell/port.glb --scene $d/scene --masks $d/masks --inpainted $d/inp --out $d/rem.glb
  T texture-bake $B/texture-bake --quiet --mesh $d/rem.glb --scene $d/scene --masks $d/masks --inpainted $d/inp --out $d/baked.glb
  rm -rf $d
done

