import json, sys, numpy as np
from PIL import Image
from shapely.geometry import Polygon
from rasterio.features import rasterize
masks=sys.argv[1]
G=0.46; C=0.4572
T=json.load(open('/work/h6/segment/tests/data/autzen-lot-north-truth.geojson'))
def to_px(X,Y):
    c=(X-637200)/1.5-0.5; r=(853050-Y)/1.5-0.5
    return (c*C/G-0.5+0.5, r*C/G-0.5+0.5)  # edge coords for rasterize (pixel i spans [i,i+1])
truth={'car':[],'building':[],'tree':[]}
for f in T['features']:
    rings=f['geometry']['coordinates']
    p=Polygon([to_px(*q) for q in rings[0]],[[to_px(*q) for q in r] for r in rings[1:]])
    truth[f['properties']['class']].append(p)
d=json.load(open(masks+'/detections/r000c000.json'))
rem=[r for r in d if r['decision']=='remove']
def rectpoly(f):
    cx,cy=f['center_px']; L=f['length_m']/G; W=f['width_m']/G; a=np.radians(f['angle_deg'])
    u=np.array([np.cos(a),-np.sin(a)]); v=np.array([np.sin(a),np.cos(a)])
    c=np.array([cx,cy])
    return Polygon([c+s*L/2*u+t*W/2*v for s,t in [(-1,-1),(1,-1),(1,1),(-1,1)]])
dp=[(r,rectpoly(r['features'])) for r in rem if r.get('features')]
cars=truth['car']
used=set(); tp=0; ious=[]
pairs=[]
for i,t in enumerate(cars):
    for j,(r,p) in enumerate(dp):
        if t.intersects(p):
            iou=t.intersection(p).area/t.union(p).area
            pairs.append((iou,i,j))
pairs.sort(reverse=True); mt=set(); md=set()
for iou,i,j in pairs:
    if iou<0.5: break
    if i in mt or j in md: continue
    mt.add(i); md.add(j); ious.append(iou)
print(f"cars: truth {len(cars)} removed objects {len(dp)} matched {len(mt)} recall {len(mt)/len(cars):.3f} precision {len(md)/max(1,len(dp)):.3f} mean IoU {np.mean(ious) if ious else 0:.2f}")
# any-overlap recall
ov=sum(1 for t in cars if any(t.intersects(p) and t.intersection(p).area>0.2*t.area for r,p in dp))
print('cars with ≥20% covered by a removed rect:',ov)
mask=np.array(Image.open(masks+'/r000c000.png'))[:296,:660]>0
sh=(296,660)
def rast(polys): return rasterize([(p,1) for p in polys],out_shape=sh,all_touched=False).astype(bool) if polys else np.zeros(sh,bool)
B=rast(truth['building']); Tr=rast(truth['tree']); Ca=rast(cars)
px=G*G
print(f"building area {B.sum()*px:.0f} m², masked {(mask&B).sum()*px:.1f} m² = {100*(mask&B).sum()/B.sum():.2f} %")
print(f"tree area {Tr.sum()*px:.0f} m², masked {(mask&Tr).sum()*px:.1f} m² = {100*(mask&Tr).sum()/Tr.sum():.2f} %")
bare=mask&~B&~Tr&~Ca
print(f"car footprint {Ca.sum()*px:.0f} m², masked on cars {(mask&Ca).sum()*px:.0f} m², masked bare ground {bare.sum()*px:.0f} m² = {bare.sum()/Ca.sum():.2f} x cars")
from collections import Counter
print(Counter((r['class'],r['decision']) for r in d))
# unmatched truth cars: what did they become?
miss=[i for i in range(len(cars)) if i not in mt]
allp=[(r,rectpoly(r['features'])) for r in d if r.get('features')]
cc=Counter()
for i in miss:
    t=cars[i]; best=None
    for r,p in allp:
        if t.intersects(p):
            a=t.intersection(p).area/t.area
            if best is None or a>best[0]: best=(a,r)
    cc[(best[1]['class'] if best and best[0]>0.3 else 'none')]+=1
print('missed cars became:',cc)
json.dump({'miss':[list(cars[i].centroid.coords[0]) for i in miss]},open('/tmp/h6v/miss.json','w'))
