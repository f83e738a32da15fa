import numpy as np, json
from scipy import ndimage as ndi
from PIL import Image
z=np.load('z.npy'); nb=np.load('nb.npy'); n=np.load('n.npy'); H,W=z.shape; C=0.4572
m=ndi.uniform_filter(z,3); m2=ndi.uniform_filter(z*z,3); sd=np.sqrt(np.maximum(m2-m*m,0))
hi=nb>2.2
lab,k=ndi.label(hi)
bld=np.zeros((H,W),bool); tree=np.zeros((H,W),bool)
for i,sl in enumerate(ndi.find_objects(lab)):
    r=lab[sl]==i+1; a=r.sum()*C*C
    rough=np.median(sd[sl][r])
    if a>=40 and rough<0.3: bld[sl]|=r
bld=ndi.binary_fill_holes(ndi.binary_closing(bld,iterations=1))&(nb>1.0) | bld
# trees: local nDSM > 1.8, rough, not building
t=(n>1.8)&~ndi.binary_dilation(bld,iterations=2)
t=ndi.binary_closing(t,iterations=1)&(n>1.0)
lab,k=ndi.label(t)
for i,sl in enumerate(ndi.find_objects(lab)):
    r=lab[sl]==i+1; a=r.sum()*C*C
    if a<4: continue
    rough=np.median(sd[sl][r]); ht=np.percentile(n[sl][r],95)
    if rough>0.35 and ht>2.5: tree[sl]|=r
np.save('bld.npy',bld); np.save('tree.npy',tree)
print(bld.sum()*C*C, tree.sum()*C*C)
gy,gx=np.gradient(z,C); sl_=np.arctan(np.hypot(gx,gy)); asp=np.arctan2(-gx,gy)
hs=np.clip(np.sin(np.radians(45))*np.cos(sl_)+np.cos(np.radians(45))*np.sin(sl_)*np.cos(np.radians(315)-asp),0,1)
img=np.stack([hs*200,hs*200,hs*200],-1)
img[bld]=img[bld]*0.5+np.array([255,60,60])*0.5
img[tree]=img[tree]*0.5+np.array([40,220,40])*0.5
Image.fromarray(img.astype(np.uint8)).resize((1332,600),Image.NEAREST).save('bt.png')
