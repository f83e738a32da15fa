import numpy as np, json
from scipy import ndimage as ndi
z=np.load('z.npy'); H,W=z.shape; C=0.4572
g=ndi.grey_opening(z,size=(201,201))
# smooth the ground a bit: opening of big window is ground-ish (low).
nb=z-g
np.save('nb.npy',nb)
hi=nb>2.2
lab,k=ndi.label(hi)
# roughness: local std of z in 3x3
m=ndi.uniform_filter(z,3); m2=ndi.uniform_filter(z*z,3); sd=np.sqrt(np.maximum(m2-m*m,0))
out=np.zeros((H,W),np.int32)
info=[]
for i,sl in enumerate(ndi.find_objects(lab)):
    r=lab[sl]==i+1; a=r.sum()*C*C
    if a<25: continue
    rough=np.median(sd[sl][r])
    info.append((i+1,a,rough,sl[1].start,sl[0].start))
for t in sorted(info,key=lambda t:-t[1])[:40]: print(t)
