import numpy as np, json
import rasterio.features
from shapely.geometry import shape, mapping, Polygon
from affine import Affine
X0,Y0,S=637200.0,853050.0,1.5
tr=Affine(S,0,X0,0,-S,Y0)
feats=[]
for c in json.load(open('all.json')):
    ring=[[round(X0+S*(x+0.5),3),round(Y0-S*(y+0.5),3)] for x,y in c['corners']]
    ring.append(ring[0])
    feats.append({'type':'Feature','properties':{'class':'car'},'geometry':{'type':'Polygon','coordinates':[ring]}})
for name,f in [('building','bld.npy'),('tree','tree.npy')]:
    m=np.load(f).astype(np.uint8)
    for geom,v in rasterio.features.shapes(m,mask=m>0,transform=tr):
        p=shape(geom).simplify(0.75)
        if p.area< (4/0.0929): continue  # < 4 m² in ft²
        g=mapping(p)
        g={'type':g['type'],'coordinates':[[[round(a,2),round(b,2)] for a,b in r] for r in g['coordinates']]}
        feats.append({'type':'Feature','properties':{'class':name},'geometry':g})
fc={'type':'FeatureCollection','name':'autzen-lot-north-truth',
 'crs':{'type':'name','properties':{'name':'urn:ogc:def:crs:EPSG::2992'}},
 'attribution':'Derived from the Autzen Stadium lidar in PDAL/data (entwine/data/binary, commit ce002425), CC-BY-4.0: PDAL/data; lidar Watershed Sciences 2010; colour USDA NAIP 2009 (public domain). Labels: deocclude project, CC-BY-4.0.',
 'description':'Parked cars (rectangles), building outlines and tree crowns of ../shared/data/autzen-lot-north, digitised on dsm.tif (1.5 ft cells; CRS of autzen-srs.wkt, NAD83(HARN) / Oregon GIC Lambert, international feet; x = 637200 + 1.5 col, y = 853050 - 1.5 row at cell corners). Cars proposed by a row/rectangle fitter on the nDSM and checked by eye on hillshade crops; buildings = smooth raised components, trees = rough raised components, checked by eye.',
 'features':feats}
json.dump(fc,open('truth.geojson','w'))
from collections import Counter
print(Counter(f['properties']['class'] for f in feats))
