import numpy as np, json
from PIL import Image, ImageDraw
from scipy import ndimage as ndi
n=np.load('n.npy'); H,W=n.shape
C=0.4572
def minrect(pts):
    # pts: (k,2) x,y pixel centres; returns corners of min-area rect (pixel edges incl.)
    best=None
    for a in np.radians(np.arange(0,90,2.0)):
        c,s=np.cos(a),np.sin(a)
        u=pts[:,0]*c+pts[:,1]*s; v=-pts[:,0]*s+pts[:,1]*c
        u0,u1,v0,v1=u.min()-.5,u.max()+.5,v.min()-.5,v.max()+.5
        A=(u1-u0)*(v1-v0)
        if best is None or A<best[0]: best=(A,a,u0,u1,v0,v1)
    A,a,u0,u1,v0,v1=best; c,s=np.cos(a),np.sin(a)
    cs=[(u*c-v*s,u*s+v*c) for u,v in [(u0,v0),(u1,v0),(u1,v1),(u0,v1)]]
    return A,cs,(u1-u0),(v1-v0)
tall=n>2.8
tallg=ndi.binary_dilation(tall,iterations=1)
m=(n>1.0)&~tallg
m=ndi.binary_opening(m,structure=np.ones((2,2)))
lab,k=ndi.label(m,structure=np.ones((3,3)))
cands=[]
for i,sl in enumerate(ndi.find_objects(lab)):
    yy,xx=np.nonzero(lab[sl]==i+1)
    if len(yy)<8: continue
    pts=np.stack([xx+sl[1].start,yy+sl[0].start],1).astype(float)
    A,cs,L1,L2=minrect(pts)
    L,Wd=max(L1,L2)*C,min(L1,L2)*C
    if 2.8<=L<=7.0 and 1.2<=Wd<=3.0:
        cands.append({'id':len(cands),'corners':[[round(x,2),round(y,2)] for x,y in cs],'L':round(L,2),'W':round(Wd,2),'h':round(float(np.percentile(n[lab==i+1],90)),2)})
json.dump(cands,open('cands.json','w'),indent=0)
print(len(cands))
