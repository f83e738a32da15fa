import numpy as np, json, sys
from PIL import Image, ImageDraw
z=np.load('z.npy'); n=np.load('n.npy')
gy,gx=np.gradient(z,0.4572)
sl=np.arctan(np.hypot(gx,gy)); az=np.radians(315); alt=np.radians(45)
asp=np.arctan2(-gx,gy)
hs=np.sin(alt)*np.cos(sl)+np.cos(alt)*np.sin(sl)*np.cos(az-asp)
hs=np.clip(hs,0,1)
r=np.clip(n/2.0,0,1)
img=np.stack([hs*200+r*55, hs*200, hs*200],-1).astype(np.uint8)
cands=json.load(open(sys.argv[1]))
x0,y0,x1,y1,s=map(int,sys.argv[2:7]); out=sys.argv[7]
im=Image.fromarray(img[y0:y1,x0:x1]).resize(((x1-x0)*s,(y1-y0)*s),Image.NEAREST)
d=ImageDraw.Draw(im)
for x in range(x0 - x0%10, x1, 10):
    if x>=x0: d.line([((x-x0)*s,0),((x-x0)*s,6)],fill=(255,0,0)); d.text(((x-x0)*s+1,7),str(x),fill=(255,0,0))
for y in range(y0 - y0%10, y1, 10):
    if y>=y0: d.line([(0,(y-y0)*s),(6,(y-y0)*s)],fill=(255,0,0)); d.text((7,(y-y0)*s+1),str(y),fill=(255,0,0))
for c in cands:
    cs=[((x+0.5-x0)*s,(y+0.5-y0)*s) for x,y in c['corners']]
    d.polygon(cs,outline=(0,160,255))
    cx=sum(p[0] for p in cs)/4; cy=sum(p[1] for p in cs)/4
    d.text((cx-6,cy-5),str(c['id']),fill=(0,0,255))
im.save(out)
