import numpy as np, tifffile
from scipy import ndimage as ndi
d='/work/shared/data/autzen-trim/'
z=tifffile.imread(d+'autzen_trim_dsm.tif').astype(float)*0.3048
t=tifffile.imread(d+'autzen_trim_dtm.tif').astype(float)*0.3048
gsd=0.9144
def opening(a,r): return ndi.grey_opening(a,size=(2*r+1,2*r+1),mode='reflect')
def pmf(z,slope=0.3,dh0=0.3,dhmax=2.5,maxw=50):
    rmax=round(maxw/gsd/2); rs=[]; rm=0.25
    while True:
        r=min(max(1,round(rm/gsd)),rmax)
        if not rs or rs[-1]!=r: rs.append(r)
        if r>=rmax: break
        rm*=1.5
    surf=z.copy(); fl=np.zeros(z.shape,bool); prev=1
    for r in rs:
        o=opening(surf,r); side=2*r+1
        dh=min(dh0+slope*(side-prev)*gsd,dhmax)
        fl|=(surf-o)>dh; surf=o; prev=side
    ex=ndi.binary_dilation(fl,iterations=max(0,round(0.5/gsd)))
    # interpolate: nearest-ish via iterative diffusion
    g=np.where(ex,np.nan,z)
    from scipy.interpolate import griddata
    yy,xx=np.nonzero(~np.isnan(g)); qy,qx=np.nonzero(np.isnan(g))
    g[qy,qx]=griddata((yy,xx),g[yy,xx],(qy,qx),method='linear')
    g=np.where(np.isnan(g),surf,g)
    return np.minimum(np.maximum(g,surf),z), fl
o50=opening(z,round(50/gsd/2))
p,fl=pmf(z)
for name,g in [('opening 50 m',o50),('PMF',p)]:
    e=g-t
    print(f"{name}: ground − DTM: median {np.median(e):+.2f} m, p5 {np.percentile(e,5):+.2f}, min {e.min():+.2f}; area more than 0.5 m below the DTM {np.sum(e<-0.5)*gsd*gsd:.0f} m²; RMSE {np.sqrt(np.mean(e**2)):.2f} m")
raised=(z-t)>0.6
print('truth raised (dsm-dtm>0.6 m):',raised.sum()*gsd*gsd)
for name,g in [('opening 50 m',o50),('PMF',p)]:
    r=(z-g)>0.5
    print(name,'raised',r.sum()*gsd*gsd,'m², of which on lidar ground (dsm-dtm<0.3):',(r&((z-t)<0.3)).sum()*gsd*gsd)
for s in [0.15,0.3,0.6]:
    g,_=pmf(z,slope=s); e=g-t; r=(z-g)>0.5
    print(f"slope {s}: >0.5 m below DTM {np.sum(e<-0.5)*gsd*gsd:.0f} m², raised {r.sum()*gsd*gsd:.0f} m² (on lidar ground {(r&((z-t)<0.3)).sum()*gsd*gsd:.0f}), truth-raised found {(r&raised).sum()/raised.sum():.2f}")
