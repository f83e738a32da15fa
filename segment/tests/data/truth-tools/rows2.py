import numpy as np, json
n=np.load('n.npy'); H,W=n.shape
raised=(n>0.8)&(n<3.0)
def row(p0,p1,D):
    p0=np.array(p0,float); p1=np.array(p1,float)
    L=np.linalg.norm(p1-p0); t_hat=(p1-p0)/L; s_hat=np.array([-t_hat[1],t_hat[0]])
    nt=int(np.ceil(L)); ns=int(2*D)+1
    # sample raised on a (t,s) grid at 1 px steps
    g=np.zeros((ns,nt),bool)
    for i in range(nt):
        for j in range(ns):
            p=p0+t_hat*(i+0.5)+s_hat*(j-D)
            x,y=int(round(p[0])),int(round(p[1]))
            if 0<=x<W and 0<=y<H: g[j,i]=raised[y,x]
    prof=g.mean(0); on=prof>0.3
    out=[]; i=0
    while i<nt:
        if on[i]:
            j=i
            while j+1<nt and on[j+1]: j+=1
            wpx=j-i+1
            if wpx>=3:
                k=max(1,round(wpx/4.6)) if wpx>6 else 1
                for q in range(k):
                    a=i+round(q*wpx/k); b=i+round((q+1)*wpx/k)-1
                    col=g[:,a:b+1].mean(1)>0.34
                    ss=np.nonzero(col)[0]
                    if len(ss)<5: continue
                    c0,c1=ss.min()-D-0.5,ss.max()-D+0.5
                    ta,tb=a,b+1
                    cs=[p0+t_hat*t+s_hat*s for t,s in [(ta,c0),(tb,c0),(tb,c1),(ta,c1)]]
                    out.append([[round(float(c[0]),2),round(float(c[1]),2)] for c in cs])
            i=j+1
        else: i+=1
    return out
def hrow(xa,xb,ya,yb):  # cars with long axis vertical, row runs along x
    return row((xa-0.5,(ya+yb)/2),(xb+0.5,(ya+yb)/2),(yb-ya)/2)
def vrow(xa,xb,ya,yb):  # cars with long axis horizontal, row runs along y
    return row(((xa+xb)/2,ya-0.5),((xa+xb)/2,yb+0.5),(xb-xa)/2)
rows=[hrow(76,178,71,85),hrow(112,134,48,65),hrow(224,340,150,165),hrow(224,340,179,194),hrow(224,340,194,210),
hrow(335,380,150,165),hrow(335,380,180,196),hrow(480,528,100,122),hrow(560,572,100,122),hrow(515,525,136,148),
hrow(460,500,138,150),hrow(205,330,196,212),hrow(185,335,226,239),hrow(415,450,27,45),
row((166,124),(94,200),5.5),vrow(57,76,100,155),vrow(91,104,100,160),vrow(104,118,100,160)]
cands=[c for r in rows for c in r]
json.dump([{'id':i,'corners':c} for i,c in enumerate(cands)],open('rows.json','w'))
print(len(cands))
