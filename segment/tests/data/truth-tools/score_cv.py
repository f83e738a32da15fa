# Re-scores a masks folder against the truth with exact rectangle IoU (numpy + OpenCV only),
# and says what each missed label became. Usage: score_cv.py MASKS [TRUTH.geojson] [-v];
# the scene must lie beside MASKS as `scene/` (SEGMENT_AUTZEN_OUT=DIR/masks does that).
import json,sys,numpy as np,cv2
out=sys.argv[1]; truthf=sys.argv[2] if len(sys.argv)>2 else __import__('os').path.join(__import__('os').path.dirname(__file__), '..', 'autzen-lot-north-truth.geojson')
sc=json.load(open(out.rstrip('/').rsplit('/',1)[0]+'/scene/manifest.json'))
g=sc['grid']; gsd=g['gsd']; X0=g['x0']; Y0=g['y0']
T=json.load(open(truthf))
def m(q):
  c=(q[0]-637200)/1.5-0.5; r=(853050-q[1])/1.5-0.5
  return [(c*0.4572-X0)/gsd,(Y0+r*0.4572)/gsd]
cars=[np.array([m(q) for q in f['geometry']['coordinates'][0][:-1]],np.float32) for f in T['features'] if f['properties']['class']=='car']
D=json.load(open(out+'/detections/r000c000.json'))
def rect(f):
  cx,cy=f['center_px']; L=f['length_m']/gsd; W=f['width_m']/gsd; a=np.radians(f['angle_deg'])
  u=np.array([np.cos(a),-np.sin(a)]); v=np.array([np.sin(a),np.cos(a)]); c=np.array([cx,cy])
  return np.array([c+s*L/2*u+t*W/2*v for s,t in [(-1,-1),(1,-1),(1,1),(-1,1)]],np.float32)
def inter(a,b):
  r,p=cv2.intersectConvexConvex(a,b); return r
def area(a): return abs(cv2.contourArea(a))
allo=[(d,rect(d['features'])) for d in D if d.get('features')]
rem=[(d,r) for d,r in allo if d['decision']=='remove']
pairs=[]
for i,t in enumerate(cars):
  for j,(d,r) in enumerate(rem):
    I=inter(t,r)
    if I>0: pairs.append((I/(area(t)+area(r)-I),i,j))
pairs.sort(reverse=True); mt={}; md=set()
for iou,i,j in pairs:
  if iou<0.5: break
  if i in mt or j in md: continue
  mt[i]=j; md.add(j)
print(f"recall {len(mt)/len(cars):.3f} precision {len(md)/max(1,len(rem)):.3f} ({len(mt)} of {len(cars)}, {len(rem)} removed)")
from collections import Counter
c=Counter()
for i,t in enumerate(cars):
  if i in mt: continue
  best=(0,None,0)
  for d,r in allo:
    I=inter(t,r)
    if I>best[0]: best=(I,d,I/(area(t)+area(r)-I))
  I,d,iou=best
  if d is None: c['none']+=1; continue
  f=d['features']; tag=d['class']+'/'+d['decision']
  if d['decision']=='remove':
    tag+= ' smaller' if area(rect(f))<area(t) else ' larger'
  c[tag]+=1
print('misses:',dict(c))
fp=Counter()
for j,(d,r) in enumerate(rem):
  if j in md: continue
  ov=max([inter(t,r)/area(r) for t in cars]+[0])
  fp['overlaps car' if ov>0.2 else 'no car']+=1
print('unmatched removed:',dict(fp))
if '-v' in sys.argv:
  for i,j in mt.items():
    d=rem[j][0]['features']; (cx,cy),(a,b),_=cv2.minAreaRect(cars[i])
    print(f"match L {max(a,b)*gsd:.2f} W {min(a,b)*gsd:.2f} det {d['length_m']:.2f} {d['width_m']:.2f}")
