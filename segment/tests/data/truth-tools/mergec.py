import json
def inside(pt,poly):
    x,y=pt; c=False
    for i in range(len(poly)):
        x1,y1=poly[i]; x2,y2=poly[(i+1)%len(poly)]
        if (y1>y)!=(y2>y) and x < (x2-x1)*(y-y1)/(y2-y1)+x1: c=not c
    return c
def cen(p): return (sum(q[0] for q in p)/len(p), sum(q[1] for q in p)/len(p))
r=json.load(open('rows.json')); a=json.load(open('cands.json'))
rejects=[(160,203),(145,217),(128,243),(62,154),(527,103),(542,103),(466,103),(513,103),(230,240),(90,46),(113,46),(57,153),(134,175),(465,160)]
out=[]
for c in [x['corners'] for x in r]+[x['corners'] for x in a]:
    cc=cen(c)
    if cc[1]>268: continue
    if any(inside(p,c) for p in rejects): continue
    if any(inside(cc,p) or inside(cen(p),c) for p in out): continue
    out.append(c)
json.dump([{'id':i,'corners':p} for i,p in enumerate(out)],open('all.json','w'))
print(len(out))
