//! Writing a tileset back ([`Tileset::write`], [`Tileset::writer`]): each content as a GLB
//! at its place, the bounding volumes grown to the new content and then to the children's,
//! bottom up, and the JSON files with everything else kept.

use super::*;

impl Tileset {
    /// A scene-frame mesh of content `r` expressed in its tile's frame, as written.
    pub fn to_tile_frame(&self, r: ContentRef, mesh: &Mesh) -> Mesh {
        let m = self.scene_from_tile(r.0);
        if is_identity(&m) {
            return mesh.clone();
        }
        let inv = m.inverse();
        // Keep positions small: the origin is the content's rounded centre in tile frame.
        let centre = crate::mesh::bounding_box(mesh)
            .map(|(lo, hi)| {
                let o = DVec3::from_array(mesh.origin);
                let c = (DVec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64)
                    + DVec3::new(hi[0] as f64, hi[1] as f64, hi[2] as f64))
                    / 2.0;
                inv.transform_point3(o + c).round()
            })
            .unwrap_or(DVec3::ZERO);
        transform_mesh(mesh, &inv, centre.to_array())
    }

    /// Writes the tileset with `meshes` (scene frame, one per content) as its contents
    /// into folder `out` (normally a [`fsx::StagingDir`]'s path). Contents not given are
    /// left out of the output, which is refused: every content must be given.
    pub fn write(
        &self,
        out: &Path,
        meshes: &[(ContentRef, Mesh)],
        extras: Option<Value>,
    ) -> Result<WriteStats> {
        let all = self.contents();
        if meshes.len() != all.len() || all.iter().any(|r| !meshes.iter().any(|(m, _)| m == r)) {
            return Err(self.missing_contents(meshes.len(), all.len()));
        }
        let mut w = self.writer(out);
        for (r, mesh) in meshes {
            w.add(*r, mesh)?;
        }
        w.finish(extras)
    }

    /// An incremental [`Tileset::write`]: each content is written as soon as it is given
    /// ([`TilesetWriter::add`]), and only what `tileset.json` needs (bounding volumes,
    /// URIs, figures) is kept until [`TilesetWriter::finish`] writes the JSON files. A
    /// stage that makes one content at a time then never holds more than one.
    pub fn writer(&self, out: &Path) -> TilesetWriter<'_> {
        TilesetWriter {
            ts: self,
            out: out.to_path_buf(),
            files: self.files.iter().map(|f| f.json.clone()).collect(),
            vols: self.tiles.iter().map(|t| t.volume).collect(),
            cvols: self
                .tiles
                .iter()
                .map(|t| t.content_volumes.clone())
                .collect(),
            stats: WriteStats::default(),
            written: std::collections::BTreeSet::new(),
            given: std::collections::BTreeSet::new(),
            compress: Compress::Auto,
            available: std::collections::BTreeSet::new(),
            extents: std::collections::BTreeMap::new(),
            overrides: std::collections::BTreeMap::new(),
        }
    }

    /// The content URI template of implicit tree `k`, content `i`, as written: GLB
    /// content under a `.glb` name, unless the template also names carried files.
    fn out_template(&self, k: usize, i: usize) -> String {
        let t = &self.implicit[k].content_uris[i].0;
        let carried = self.carried.iter().any(|c| {
            c.template == Some(i) && self.tiles[c.tile].implicit.is_some_and(|ic| ic.root == k)
        });
        if t.to_ascii_lowercase().ends_with(".glb") || carried {
            t.clone()
        } else {
            with_ext(t, "glb")
        }
    }

    /// Folder (tileset-relative, `/`-terminated or empty) of JSON file `f`.
    fn file_rel_dir(&self, f: usize) -> String {
        match self.files[f].rel.rsplit_once('/') {
            Some((d, _)) => format!("{d}/"),
            None => String::new(),
        }
    }

    fn missing_contents(&self, given: usize, all: usize) -> Error {
        Error::invalid(format!(
            "{}: {given} contents given, the tileset has {all}",
            self.path.display()
        ))
    }

    /// Points that enclose volume `v` of tile `t`, in the root tile frame.
    fn sample_points(&self, t: usize, v: &Volume) -> Vec<DVec3> {
        let local = self.tiles[t].local;
        match v {
            Volume::Box(b) => box_corners(b)
                .into_iter()
                .map(|p| local.transform_point3(p))
                .collect(),
            Volume::Sphere(s) => {
                let b = [
                    s[0], s[1], s[2], s[3], 0.0, 0.0, 0.0, s[3], 0.0, 0.0, 0.0, s[3],
                ];
                box_corners(&b)
                    .into_iter()
                    .map(|p| local.transform_point3(p))
                    .collect()
            }
            Volume::Region(r) => {
                let inv = self.root_transform.inverse();
                let mut out = vec![];
                for i in 0..3 {
                    for j in 0..3 {
                        for h in [r[4], r[5]] {
                            let lon = r[0] + (r[2] - r[0]) * i as f64 / 2.0;
                            let lat = r[1] + (r[3] - r[1]) * j as f64 / 2.0;
                            out.push(inv.transform_point3(geodetic_to_ecef(lat, lon, h)));
                        }
                    }
                }
                out
            }
        }
    }

    /// Grows volume `v` of tile `t` to enclose `pts` (root tile frame); true if it grew.
    fn grow(&self, t: usize, v: &mut Volume, pts: &[DVec3]) -> bool {
        match v {
            Volume::Box(b) => {
                let inv = self.tiles[t].local.inverse();
                let p: Vec<DVec3> = pts.iter().map(|p| inv.transform_point3(*p)).collect();
                grow_box(b, &p)
            }
            Volume::Sphere(s) => {
                let inv = self.tiles[t].local.inverse();
                let c = DVec3::new(s[0], s[1], s[2]);
                let r = pts
                    .iter()
                    .map(|p| (inv.transform_point3(*p) - c).length())
                    .fold(0.0, f64::max);
                if r > s[3] + 1e-6 {
                    s[3] = r + 1e-3;
                    true
                } else {
                    false
                }
            }
            Volume::Region(r) => {
                let mut grew = false;
                for p in pts {
                    let (lat, lon, h) = ecef_to_geodetic(self.root_transform.transform_point3(*p));
                    let mut ext = |i: usize, v: f64, lo: bool, pad: f64| {
                        let tol = if i >= 4 { 1e-6 } else { 1e-12 };
                        if (lo && v < r[i] - tol) || (!lo && v > r[i] + tol) {
                            r[i] = if lo { v - pad } else { v + pad };
                            grew = true;
                        }
                    };
                    ext(0, lon, true, 1e-9);
                    ext(2, lon, false, 1e-9);
                    ext(1, lat, true, 1e-9);
                    ext(3, lat, false, 1e-9);
                    ext(4, h, true, 1e-3);
                    ext(5, h, false, 1e-3);
                }
                grew
            }
        }
    }
}

fn volume_json(v: &Volume) -> Value {
    match v {
        Volume::Box(b) => json!({ "box": b.to_vec() }),
        Volume::Region(r) => json!({ "region": r.to_vec() }),
        Volume::Sphere(s) => json!({ "sphere": s.to_vec() }),
    }
}

/// Figures of a written tileset.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct WriteStats {
    pub tiles: usize,
    pub contents: usize,
    pub vertices: usize,
    pub triangles: usize,
    /// Bounding volumes that had to grow (content poking out, or a child's volume).
    pub volumes_grown: usize,
    /// Contents written with `EXT_meshopt_compression` (the rest plain).
    pub meshopt_contents: usize,
    /// Of those, contents that came Draco-compressed (Draco is not written).
    pub draco_as_meshopt: usize,
    /// Tiles of implicit trees, and the subtree files written for them.
    pub implicit_tiles: usize,
    pub subtrees: usize,
    /// Implicit contents left out because they came back empty (no triangles): their
    /// availability bit is 0.
    pub implicit_empty: usize,
    /// Implicit tiles whose content reaches more than 1 mm outside the cell their
    /// subdivision gives them, and the farthest reach (m).
    pub implicit_outside: usize,
    pub implicit_outside_max_m: f64,
    /// Implicit tiles given a grown volume in tile metadata (`TILE_BOUNDING_BOX` /
    /// `TILE_BOUNDING_REGION`): those above and their ancestors.
    pub implicit_volumes: usize,
}

/// Writes a tileset content by content ([`Tileset::writer`]).
pub struct TilesetWriter<'a> {
    ts: &'a Tileset,
    out: PathBuf,
    files: Vec<Value>,
    vols: Vec<Volume>,
    cvols: Vec<Vec<Option<Volume>>>,
    stats: WriteStats,
    written: std::collections::BTreeSet<String>,
    given: std::collections::BTreeSet<ContentRef>,
    compress: Compress,
    /// Implicit contents written (the others came back empty).
    available: std::collections::BTreeSet<ContentRef>,
    /// Per implicit tile, the extent of its written contents in its root's parameters.
    extents: std::collections::BTreeMap<usize, implicit::Extent>,
    /// Implicit tiles whose volume outgrew their cell: written as tile metadata.
    overrides: std::collections::BTreeMap<usize, Volume>,
}

impl TilesetWriter<'_> {
    /// How contents are compressed: [`Compress::Auto`] (the default) writes each content
    /// the way it came ([`Content::compression`]).
    pub fn compress(mut self, c: Compress) -> Self {
        self.compress = c;
        self
    }

    /// Writes content `r` (a scene-frame mesh) and grows its tile's volumes to it.
    pub fn add(&mut self, r: ContentRef, mesh: &Mesh) -> Result<()> {
        let ts = self.ts;
        let (t, ci) = r;
        let c = ts
            .tiles
            .get(t)
            .and_then(|tile| tile.contents.get(ci))
            .ok_or_else(|| Error::invalid(format!("{}: no content {r:?}", ts.path.display())))?;
        let tile_mesh = ts.to_tile_frame(r, mesh);
        if let Some(ic) = ts.tiles[t].implicit {
            return self.add_implicit(r, ic, tile_mesh);
        }
        let rel = match c.kind {
            ContentKind::B3dm | ContentKind::Gltf => with_ext(&c.rel, "glb"),
            ContentKind::Glb => c.rel.clone(),
        };
        if self.written.contains(&rel) {
            return Err(Error::invalid(format!(
                "{}: two contents would be written to {rel}",
                ts.path.display()
            )));
        }
        let path = fsx::safe_join(&self.out, &rel, &ts.path)?;
        let (compression, swapped) = self.compress.resolve(c.compression);
        glb::write_with(&path, &tile_mesh, compression)?;
        self.stats.meshopt_contents += usize::from(compression == Compression::Meshopt);
        self.stats.draco_as_meshopt += usize::from(swapped);
        self.written.insert(rel);
        self.given.insert(r);
        self.stats.contents += 1;
        self.stats.vertices += tile_mesh.vertex_count();
        self.stats.triangles += tile_mesh.triangle_count();
        let uri = match c.kind {
            ContentKind::Glb => c.uri.clone(),
            _ => with_ext(&c.uri, "glb"),
        };
        let obj = self.files[ts.tiles[t].file]
            .pointer_mut(&c.pointer)
            .and_then(|v| v.as_object_mut())
            .ok_or_else(|| Error::invalid(format!("{}: lost {}", ts.path.display(), c.pointer)))?;
        obj.remove("url");
        obj.insert("uri".into(), json!(uri));
        // Grow the volumes to the written content.
        let pts = tile_points(&tile_mesh);
        let local = ts.tiles[t].local;
        let root_pts: Vec<DVec3> = pts.iter().map(|p| local.transform_point3(*p)).collect();
        if ts.grow(t, &mut self.vols[t], &root_pts) {
            self.stats.volumes_grown += 1;
        }
        if let Some(cv) = self.cvols[t][ci].as_mut()
            && ts.grow(t, cv, &root_pts)
        {
            self.stats.volumes_grown += 1;
        }
        Ok(())
    }

    /// [`TilesetWriter::add`] for a content of an implicit tile: written at its URI
    /// template's place, or left out (availability 0) when it has no triangles; its extent
    /// is kept for the availability and the root volume in [`TilesetWriter::finish`].
    fn add_implicit(&mut self, r: ContentRef, ic: ImplicitCoord, tile_mesh: Mesh) -> Result<()> {
        let ts = self.ts;
        let (t, ci) = r;
        let c = &ts.tiles[t].contents[ci];
        let i = c.template.unwrap_or(0);
        self.given.insert(r);
        if tile_mesh.triangle_count() == 0 {
            self.stats.implicit_empty += 1;
            return Ok(());
        }
        let rel = format!(
            "{}{}",
            ts.file_rel_dir(ts.tiles[t].file),
            implicit::expand(&ts.out_template(ic.root, i), &ic)
        );
        if !self.written.insert(rel.clone()) {
            return Err(Error::invalid(format!(
                "{}: two contents would be written to {rel}",
                ts.path.display()
            )));
        }
        let path = fsx::safe_join(&self.out, &rel, &ts.path)?;
        let (compression, swapped) = self.compress.resolve(c.compression);
        glb::write_with(&path, &tile_mesh, compression)?;
        self.stats.meshopt_contents += usize::from(compression == Compression::Meshopt);
        self.stats.draco_as_meshopt += usize::from(swapped);
        self.available.insert(r);
        self.stats.contents += 1;
        self.stats.vertices += tile_mesh.vertex_count();
        self.stats.triangles += tile_mesh.triangle_count();
        let root = &ts.implicit[ic.root];
        let rv = root.volume;
        let local = ts.tiles[t].local;
        let e = self
            .extents
            .entry(t)
            .or_insert([[f64::INFINITY, f64::NEG_INFINITY]; 3]);
        for p in tile_points(&tile_mesh) {
            let q = implicit::param(ts, &rv, &local, local.transform_point3(p));
            for k in 0..3 {
                e[k][0] = e[k][0].min(q[k]);
                e[k][1] = e[k][1].max(q[k]);
            }
        }
        Ok(())
    }

    /// The implicit trees' root volumes grown where they may grow (the axes their scheme
    /// does not divide), every implicit tile's volume derived from its root's again, and
    /// contents reaching outside their tile counted.
    fn implicit_volumes(&mut self) {
        let ts = self.ts;
        for (k, root) in ts.implicit.iter().enumerate() {
            let rv = root.volume;
            let mut all = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
            for (&t, e) in &self.extents {
                let Some(ic) = ts.tiles[t].implicit.filter(|c| c.root == k) else {
                    continue;
                };
                for d in 0..3 {
                    all[d][0] = all[d][0].min(e[d][0]);
                    all[d][1] = all[d][1].max(e[d][1]);
                }
                let out = implicit::outside(&rv, root.scheme, &ic, e);
                if out > 1e-3 {
                    self.stats.implicit_outside += 1;
                    self.stats.implicit_outside_max_m = self.stats.implicit_outside_max_m.max(out);
                }
            }
            let grown = implicit::grow_root(&rv, root.scheme, &all);
            if grown != rv {
                self.stats.volumes_grown += 1;
            }
            let tree: Vec<usize> = (0..ts.tiles.len())
                .filter(|&t| ts.tiles[t].implicit.is_some_and(|c| c.root == k))
                .collect();
            for &t in &tree {
                let ic = ts.tiles[t].implicit.expect("implicit");
                self.vols[t] = implicit::subdivide(&grown, root.scheme, &ic);
                self.stats.implicit_tiles += 1;
            }
            // A tile's volume must hold its content and its children's volumes; where
            // the cell does not, the grown volume goes into tile metadata (the cell
            // itself stays the subdivision's).
            let dims = root.scheme.dims();
            let mut ranges: std::collections::BTreeMap<usize, implicit::Extent> =
                Default::default();
            for &t in tree.iter().rev() {
                let ic = ts.tiles[t].implicit.expect("implicit");
                let mut r = match self.extents.get(&t) {
                    Some(e) => implicit::widen(&rv, root.scheme, &ic, e),
                    None => implicit::cell(&rv, root.scheme, &ic).0,
                };
                for ch in &ts.tiles[t].children {
                    if let Some(cr) = ranges.get(ch) {
                        for i in 0..dims {
                            r[i][0] = r[i][0].min(cr[i][0]);
                            r[i][1] = r[i][1].max(cr[i][1]);
                        }
                    }
                }
                ranges.insert(t, r);
            }
            for &t in &tree {
                let ic = ts.tiles[t].implicit.expect("implicit");
                let cell = implicit::cell(&rv, root.scheme, &ic).0;
                let r = &ranges[&t];
                if (0..dims).any(|i| r[i] != cell[i]) {
                    let v = implicit::with_ranges(&self.vols[t], &rv, root.scheme, &ic, r);
                    self.overrides.insert(t, v);
                }
            }
        }
    }

    /// Writes the subtree files of every implicit tree (availability from what was
    /// written) and the content templates of their roots.
    fn implicit_files(&mut self) -> Result<()> {
        let ts = self.ts;
        for (k, root) in ts.implicit.iter().enumerate() {
            let rt = &ts.tiles[root.tile];
            let carried = |t: usize, i: usize| {
                ts.carried
                    .iter()
                    .any(|c| c.tile == t && c.template == Some(i))
            };
            let grown = (0..ts.tiles.len())
                .filter(|t| ts.tiles[*t].implicit.is_some_and(|c| c.root == k))
                .any(|t| self.overrides.contains_key(&t));
            let with_volumes = grown && implicit::add_volume_class(&mut self.files[rt.file]);
            if grown && !with_volumes {
                eprintln!(
                    "warning: {}: the tileset's schema is external (schemaUri): grown implicit \
                     tile volumes are not written",
                    ts.path.display()
                );
            }
            let (avail, overrides, vols) = (&self.available, &self.overrides, &self.vols);
            let subs = implicit::collect_subtrees(
                ts,
                k,
                |t, i| {
                    carried(t, i)
                        || ts.tiles[t]
                            .contents
                            .iter()
                            .enumerate()
                            .any(|(ci, c)| c.template == Some(i) && avail.contains(&(t, ci)))
                },
                |t| with_volumes.then(|| overrides.get(&t).copied().unwrap_or(vols[t])),
            );
            if with_volumes {
                self.stats.implicit_volumes += self.overrides.len();
            }
            let dir = ts.file_rel_dir(rt.file);
            for (key, bits) in &subs {
                let at = ImplicitCoord {
                    root: k,
                    level: key.0,
                    x: key.1,
                    y: key.2,
                    z: key.3,
                };
                let rel = format!("{dir}{}", implicit::expand(&root.subtree_uri, &at));
                let path = fsx::safe_join(&self.out, &rel, &ts.path)?;
                let bin_name = with_ext(
                    path.file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default()
                        .as_str(),
                    "bin",
                );
                let (bytes, bin) = implicit::subtree_bytes(
                    bits,
                    root.scheme,
                    root.subtree_levels,
                    root.binary_subtrees,
                    &bin_name,
                    &path,
                )?;
                if let Some(bin) = bin {
                    fsx::write_bytes_atomic(&path.with_file_name(&bin_name), &bin)?;
                }
                fsx::write_bytes_atomic(&path, &bytes)?;
                self.stats.subtrees += 1;
            }
            for (i, (_, ptr)) in root.content_uris.iter().enumerate() {
                let uri = ts.out_template(k, i);
                if let Some(o) = self.files[rt.file]
                    .pointer_mut(ptr)
                    .and_then(|v| v.as_object_mut())
                {
                    o.remove("url");
                    o.insert("uri".into(), json!(uri));
                }
            }
        }
        if ts.implicit.iter().any(|r| r.metadata) {
            eprintln!(
                "warning: {}: implicit subtrees carried metadata (property tables): not written \
                 back",
                ts.path.display()
            );
        }

        Ok(())
    }

    /// Contents written so far.
    pub fn written(&self) -> usize {
        self.given.len()
    }

    /// Grows every parent's volume around its children's and writes the JSON files
    /// (`extras` merged into the main file's); refused unless every content was added.
    pub fn finish(mut self, extras: Option<Value>) -> Result<WriteStats> {
        let ts = self.ts;
        let all = ts.contents();
        if self.given.len() != all.len() || all.iter().any(|r| !self.given.contains(r)) {
            return Err(ts.missing_contents(self.given.len(), all.len()));
        }
        self.implicit_volumes();
        self.implicit_files()?;
        let (vols, cvols, files, stats) = (
            &mut self.vols,
            &self.cvols,
            &mut self.files,
            &mut self.stats,
        );
        // Children inside parents, bottom up (children have larger indices).
        for t in (1..ts.tiles.len()).rev() {
            // An implicit tile's volume is its root's subdivided: only the root grows.
            if ts.tiles[t].implicit.is_some_and(|c| c.level > 0) {
                continue;
            }
            let p = ts.tiles[t].parent.expect("non-root tiles have parents");
            let pts = ts.sample_points(t, self.overrides.get(&t).unwrap_or(&vols[t]));
            let mut v = vols[p];
            if ts.grow(p, &mut v, &pts) {
                stats.volumes_grown += 1;
            }
            vols[p] = v;
        }
        for (t, tile) in ts.tiles.iter().enumerate() {
            if tile.implicit.is_some_and(|c| c.level > 0) {
                continue;
            }
            let f = &mut files[tile.file];
            let obj = f
                .pointer_mut(&tile.pointer)
                .and_then(|v| v.as_object_mut())
                .ok_or_else(|| {
                    Error::invalid(format!("{}: lost {}", ts.path.display(), tile.pointer))
                })?;
            obj.insert("boundingVolume".into(), volume_json(&vols[t]));
            for (ci, c) in tile.contents.iter().enumerate() {
                if let Some(cv) = &cvols[t][ci]
                    && let Some(o) = f.pointer_mut(&c.pointer).and_then(|v| v.as_object_mut())
                {
                    o.insert("boundingVolume".into(), volume_json(cv));
                }
            }
        }
        for c in &ts.carried {
            let to = fsx::safe_join(&self.out, &c.rel, &ts.path)?;
            if let Some(dir) = to.parent() {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            std::fs::copy(&c.path, &to).map_err(|e| {
                Error::io(
                    &to,
                    std::io::Error::new(e.kind(), format!("copying {}: {e}", c.path.display())),
                )
            })?;
        }
        for (i, (file, json)) in ts.files.iter().zip(files.iter_mut()).enumerate() {
            if let Some(a) = json.get_mut("asset").and_then(|a| a.as_object_mut()) {
                // GLB content is core 3D Tiles 1.1; our GLBs are Y-up.
                a.insert("version".into(), json!("1.1"));
                a.remove("gltfUpAxis");
            }
            if i == 0
                && let Some(e) = &extras
                && let Some(o) = json.as_object_mut()
            {
                let mut ex = match o.remove("extras") {
                    Some(Value::Object(m)) => m,
                    _ => serde_json::Map::new(),
                };
                if let Value::Object(m) = e {
                    ex.extend(m.clone());
                }
                o.insert("extras".into(), Value::Object(ex));
            }
            let path = fsx::safe_join(&self.out, &file.rel, &ts.path)?;
            fsx::write_json_atomic(&path, json)?;
        }
        stats.tiles = ts.tiles.len();
        if stats.draco_as_meshopt > 0 {
            let what = ts.path.display().to_string();
            eprintln!(
                "{}",
                crate::mesh::compress::draco_warning(&what, stats.draco_as_meshopt)
            );
        }
        Ok(self.stats)
    }
}

fn with_ext(rel: &str, ext: &str) -> String {
    match rel.rsplit_once('.') {
        Some((stem, _)) if !stem.is_empty() && !stem.ends_with('/') => format!("{stem}.{ext}"),
        _ => format!("{rel}.{ext}"),
    }
}

/// Every vertex used by a triangle, in the mesh's frame (origin added), f64.
fn tile_points(mesh: &Mesh) -> Vec<DVec3> {
    let o = DVec3::from_array(mesh.origin);
    let mut out = vec![];
    for p in &mesh.primitives {
        let mut used = vec![false; p.positions.len()];
        for t in &p.indices {
            for &i in t {
                used[i as usize] = true;
            }
        }
        for (v, u) in p.positions.iter().zip(used) {
            if u {
                out.push(o + DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
            }
        }
    }
    out
}
