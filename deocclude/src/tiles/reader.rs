//! Reading a tileset: the JSON files (external tilesets spliced in) into the flat
//! [`Tile`] list with composed transforms, the scene frame, each content read into the
//! scene frame ([`Tileset::load_content`]), and the finest level of detail as one mesh
//! ([`load_finest`]).

use super::*;

pub(super) fn fmt(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::format(path, msg)
}

pub(super) fn numbers<const N: usize>(
    v: &Value,
    what: &str,
    ctx: &Path,
    ptr: &str,
) -> Result<[f64; N]> {
    let a = v.as_array().filter(|a| a.len() == N).ok_or_else(|| {
        fmt(
            ctx,
            format!("{ptr}: {what} must be an array of {N} numbers"),
        )
    })?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x
            .as_f64()
            .filter(|f| f.is_finite())
            .ok_or_else(|| fmt(ctx, format!("{ptr}: {what} has a non-number {x}")))?;
    }
    Ok(out)
}

pub(super) fn parse_volume(v: Option<&Value>, ctx: &Path, ptr: &str) -> Result<Volume> {
    let v = v.and_then(|v| v.as_object()).ok_or_else(|| {
        fmt(
            ctx,
            format!("{ptr}: boundingVolume missing or not an object"),
        )
    })?;
    if let Some(b) = v.get("box") {
        return Ok(Volume::Box(numbers(b, "boundingVolume.box", ctx, ptr)?));
    }
    if let Some(r) = v.get("region") {
        let r: [f64; 6] = numbers(r, "boundingVolume.region", ctx, ptr)?;
        if r[1] > r[3] || r[4] > r[5] {
            return Err(fmt(
                ctx,
                format!("{ptr}: boundingVolume.region has south > north or min height > max"),
            ));
        }
        return Ok(Volume::Region(r));
    }
    if let Some(s) = v.get("sphere") {
        let s: [f64; 4] = numbers(s, "boundingVolume.sphere", ctx, ptr)?;
        if s[3] < 0.0 {
            return Err(fmt(ctx, format!("{ptr}: negative sphere radius")));
        }
        return Ok(Volume::Sphere(s));
    }
    Err(fmt(
        ctx,
        format!("{ptr}: boundingVolume has none of box, region, sphere"),
    ))
}

/// Builds the flat tile list while reading the JSON files.
struct Builder {
    files: Vec<TilesetFile>,
    tiles: Vec<Tile>,
    carried: Vec<CarriedContent>,
    implicit: Vec<ImplicitRoot>,
}

/// What the expansion of one implicit tree needs from its root tile.
struct ImplicitCtx {
    k: usize,
    root_tile: usize,
    file: usize,
    file_path: PathBuf,
    file_dir: PathBuf,
    file_rel_dir: String,
    scheme: Scheme,
    subtree_levels: u32,
    available_levels: u32,
    subtree_uri: String,
    contents: Vec<(String, String)>,
    /// The level-0 volume the tree is subdivided from.
    basis: Volume,
    /// Schema properties that give tile volumes (`implicit::volume_properties`).
    volume_props: Vec<(String, String, usize)>,
}

impl Builder {
    fn open_file(&mut self, rel: String, path: &Path) -> Result<usize> {
        if self.files.len() > MAX_EXTERNAL * 64 {
            return Err(fmt(path, "too many external tilesets"));
        }
        let bytes = fsx::read_limited(path, MAX_JSON_BYTES, "file size")?;
        let json: Value = serde_json::from_slice(&bytes)
            .map_err(|e| fmt(path, format!("not a tileset: bad JSON: {e}")))?;
        let asset = json
            .get("asset")
            .ok_or_else(|| fmt(path, "not a tileset: no \"asset\""))?;
        let version = asset.get("version").and_then(|v| v.as_str()).unwrap_or("");
        if !matches!(version, "1.0" | "1.1") {
            return Err(fmt(
                path,
                format!("asset.version {version:?}: only 3D Tiles 1.0 and 1.1 are read"),
            ));
        }
        if json.get("root").and_then(|r| r.as_object()).is_none() {
            return Err(fmt(path, "not a tileset: no \"root\" tile"));
        }
        let required: Vec<&str> = json
            .get("extensionsRequired")
            .and_then(|v| v.as_array())
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_str())
            .filter(|e| !TILESET_EXTENSIONS.contains(e))
            .collect();
        if !required.is_empty() {
            return Err(fmt(
                path,
                format!(
                    "requires the 3D Tiles extension{} {} (extensionsRequired), which deocclude \
                     does not read",
                    if required.len() > 1 { "s" } else { "" },
                    required.join(", ")
                ),
            ));
        }
        self.files.push(TilesetFile { rel, json });
        Ok(self.files.len() - 1)
    }

    /// Adds the tile at `ptr` of file `file` and its subtree.
    #[allow(clippy::too_many_arguments)]
    fn tile(
        &mut self,
        file: usize,
        file_path: &Path,
        ptr: String,
        parent: Option<usize>,
        parent_local: DMat4,
        parent_refine: Refine,
        depth: usize,
        ext_depth: usize,
        is_root: bool,
    ) -> Result<usize> {
        if depth > MAX_DEPTH {
            return Err(fmt(
                file_path,
                format!("{ptr}: tiles nested deeper than {MAX_DEPTH}"),
            ));
        }
        if self.tiles.len() >= MAX_TILES {
            return Err(fmt(file_path, format!("more than {MAX_TILES} tiles")));
        }
        let v = self.files[file]
            .json
            .pointer(&ptr)
            .cloned()
            .ok_or_else(|| fmt(file_path, format!("{ptr}: missing")))?;
        let obj = v
            .as_object()
            .ok_or_else(|| fmt(file_path, format!("{ptr}: a tile must be an object")))?;
        let implicit = implicit::info(&v, file_path, &ptr)?;
        let volume = parse_volume(obj.get("boundingVolume"), file_path, &ptr)?;
        let geometric_error = obj
            .get("geometricError")
            .and_then(|g| g.as_f64())
            .filter(|g| g.is_finite() && *g >= 0.0)
            .ok_or_else(|| {
                fmt(
                    file_path,
                    format!("{ptr}: geometricError missing or not a number ≥ 0"),
                )
            })?;
        let refine = match obj.get("refine").and_then(|r| r.as_str()) {
            None => parent_refine,
            Some(r) if r.eq_ignore_ascii_case("ADD") => Refine::Add,
            Some(r) if r.eq_ignore_ascii_case("REPLACE") => Refine::Replace,
            Some(r) => {
                return Err(fmt(
                    file_path,
                    format!("{ptr}: refine {r:?} is neither ADD nor REPLACE"),
                ));
            }
        };
        // A root tile's transform is applied by the caller: the main root's places the
        // tileset (`root_transform`), an external root's is in `parent_local`.
        let local = match obj.get("transform") {
            Some(t) if !is_root => {
                let m: [f64; 16] = numbers(t, "transform", file_path, &ptr)?;
                parent_local * DMat4::from_cols_array(&m)
            }
            _ => parent_local,
        };
        let mut contents_json: Vec<(String, &Value)> = vec![];
        if let Some(c) = obj.get("content") {
            contents_json.push((format!("{ptr}/content"), c));
        }
        if let Some(cs) = obj.get("contents") {
            let cs = cs
                .as_array()
                .ok_or_else(|| fmt(file_path, format!("{ptr}: contents must be an array")))?;
            for (i, c) in cs.iter().enumerate() {
                contents_json.push((format!("{ptr}/contents/{i}"), c));
            }
        }
        let index = self.tiles.len();
        self.tiles.push(Tile {
            file,
            pointer: ptr.clone(),
            parent,
            children: vec![],
            depth,
            geometric_error,
            refine,
            volume,
            content_volumes: vec![],
            local,
            contents: vec![],
            implicit: None,
        });
        let file_dir = file_path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let file_rel_dir = match self.files[file].rel.rsplit_once('/') {
            Some((d, _)) => format!("{d}/"),
            None => String::new(),
        };
        if let Some(info) = implicit {
            if matches!(volume, Volume::Sphere(_)) {
                return Err(fmt(
                    file_path,
                    format!("{ptr}: implicit tiling needs a box or region, not a sphere"),
                ));
            }
            if depth + info.available_levels as usize > MAX_DEPTH {
                return Err(fmt(
                    file_path,
                    format!("{ptr}: tiles nested deeper than {MAX_DEPTH}"),
                ));
            }
            let mut contents = vec![];
            for (cptr, c) in contents_json {
                let uri = c
                    .get("uri")
                    .or_else(|| c.get("url"))
                    .and_then(|u| u.as_str())
                    .ok_or_else(|| fmt(file_path, format!("{cptr}: content without a uri")))?;
                contents.push((uri.to_string(), cptr));
            }
            let k = self.implicit.len();
            self.implicit.push(ImplicitRoot {
                tile: index,
                scheme: info.scheme,
                subtree_levels: info.subtree_levels,
                available_levels: info.available_levels,
                subtree_uri: info.subtree_uri.clone(),
                content_uris: contents.clone(),
                binary_subtrees: true,
                metadata: false,
                subtrees: 0,
                volume,
            });
            let ctx = ImplicitCtx {
                k,
                root_tile: index,
                file,
                file_path: file_path.to_path_buf(),
                file_dir,
                file_rel_dir,
                scheme: info.scheme,
                subtree_levels: info.subtree_levels,
                available_levels: info.available_levels,
                subtree_uri: info.subtree_uri,
                contents,
                basis: volume,
                volume_props: implicit::volume_properties(&self.files[file].json),
            };
            let at = ImplicitCoord {
                root: k,
                level: 0,
                x: 0,
                y: 0,
                z: 0,
            };
            let sub = self.subtree(&ctx, &at)?;
            self.implicit_tile(&ctx, &sub, &at, 0, [0; 3], index)?;
            return Ok(index);
        }
        let mut externals = vec![];
        for (cptr, c) in contents_json {
            let uri = c
                .get("uri")
                .or_else(|| c.get("url"))
                .and_then(|u| u.as_str())
                .ok_or_else(|| fmt(file_path, format!("{cptr}: content without a uri")))?;
            let cv = match c.get("boundingVolume") {
                Some(b) => Some(parse_volume(Some(b), file_path, &cptr)?),
                None => None,
            };
            let at = (file_path, file_dir.as_path(), file_rel_dir.as_str());
            if let Some(ext) = self.content(index, at, cptr, uri, cv, None)? {
                externals.push(ext);
            }
        }
        let nchildren = obj
            .get("children")
            .map(|c| {
                c.as_array()
                    .map(|a| a.len())
                    .ok_or_else(|| fmt(file_path, format!("{ptr}: children must be an array")))
            })
            .transpose()?
            .unwrap_or(0);
        for i in 0..nchildren {
            let child = self.tile(
                file,
                file_path,
                format!("{ptr}/children/{i}"),
                Some(index),
                local,
                refine,
                depth + 1,
                ext_depth,
                false,
            )?;
            self.tiles[index].children.push(child);
        }
        for (rel, path) in externals {
            if ext_depth >= MAX_EXTERNAL {
                return Err(fmt(
                    &path,
                    format!("external tilesets nested deeper than {MAX_EXTERNAL}"),
                ));
            }
            let f = self.open_file(rel, &path)?;
            // An external tileset's root transform applies below the referencing tile.
            let root = self.files[f].json["root"].clone();
            let ext_local = match root.get("transform") {
                Some(t) => {
                    let m: [f64; 16] = numbers(t, "transform", &path, "/root")?;
                    local * DMat4::from_cols_array(&m)
                }
                None => local,
            };
            let child = self.tile(
                f,
                &path,
                "/root".into(),
                Some(index),
                ext_local,
                refine,
                depth + 1,
                ext_depth + 1,
                true,
            )?;
            self.tiles[index].children.push(child);
        }
        Ok(index)
    }
}

impl Builder {
    /// Adds content `uri` (named at `cptr` of the JSON file `at.0`, whose folder and
    /// tileset-relative folder are `at.1`, `at.2`) to tile `index`; an external tileset is
    /// returned for the caller to splice in.
    fn content(
        &mut self,
        index: usize,
        at: (&Path, &Path, &str),
        cptr: String,
        uri: &str,
        cv: Option<Volume>,
        template: Option<usize>,
    ) -> Result<Option<(String, PathBuf)>> {
        let (file_path, file_dir, file_rel_dir) = at;
        if uri.contains("://") || uri.starts_with("data:") {
            return Err(fmt(
                file_path,
                format!("{cptr}: content uri {uri:?}: only relative file URIs are supported"),
            ));
        }
        let uri_path = uri.split(['?', '#']).next().unwrap_or(uri);
        let path = fsx::safe_join(file_dir, uri_path, file_path)?;
        let rel = format!("{file_rel_dir}{}", uri_path.trim_start_matches("./"));
        let kind = sniff(&path)?;
        let json = match kind {
            Sniffed::Mesh(_) => crate::mesh::compress::gltf_json(&path),
            _ => None,
        };
        match kind {
            Sniffed::Tileset => return Ok(Some((rel, path))),
            Sniffed::Carried(what) => {
                eprintln!(
                    "warning: {}: {what} has no triangles: carried through unchanged (not \
                     rendered, not cleaned)",
                    path.display()
                );
                self.carried.push(CarriedContent {
                    tile: index,
                    path,
                    rel,
                    what,
                    template,
                });
            }
            Sniffed::Mesh(_) if !has_triangles(json.as_ref()) => {
                let what = "glTF content without triangles".to_string();
                eprintln!(
                    "warning: {}: {what}: carried through unchanged (not rendered, not cleaned)",
                    path.display()
                );
                self.carried.push(CarriedContent {
                    tile: index,
                    path,
                    rel,
                    what,
                    template,
                });
            }
            Sniffed::Mesh(kind) => {
                self.tiles[index].contents.push(Content {
                    uri: uri.to_string(),
                    path,
                    rel,
                    kind,
                    pointer: cptr,
                    compression: json
                        .as_ref()
                        .map_or(Compression::None, Compression::of_json),
                    template,
                });
                self.tiles[index].content_volumes.push(cv);
            }
        }
        Ok(None)
    }

    /// Reads the subtree file rooted at `at`.
    fn subtree(&mut self, ctx: &ImplicitCtx, at: &ImplicitCoord) -> Result<implicit::Subtree> {
        let uri = implicit::expand(&ctx.subtree_uri, at);
        if uri.contains("://") || uri.starts_with("data:") {
            return Err(fmt(
                &ctx.file_path,
                format!("subtree uri {uri:?}: only relative file URIs are supported"),
            ));
        }
        let path = fsx::safe_join(&ctx.file_dir, &uri, &ctx.file_path)?;
        let s = implicit::read_subtree(
            &path,
            ctx.scheme,
            ctx.subtree_levels,
            ctx.contents.len(),
            &ctx.volume_props,
        )?;
        let r = &mut self.implicit[ctx.k];
        if r.subtrees == 0 {
            r.binary_subtrees = s.binary;
        }
        r.subtrees += 1;
        r.metadata |= s.metadata;
        Ok(s)
    }

    /// Adds the implicit tile at level `l`, coordinates `lc` of subtree `sub` (rooted at
    /// `s`), when available, with its contents and the tiles below it (depth first,
    /// children in Morton order, so parents come before children as in every tileset).
    fn implicit_tile(
        &mut self,
        ctx: &ImplicitCtx,
        sub: &implicit::Subtree,
        s: &ImplicitCoord,
        l: u32,
        lc: [u64; 3],
        parent: usize,
    ) -> Result<()> {
        let bit = implicit::level_offset(ctx.scheme, l)
            + implicit::morton(ctx.scheme, lc[0], lc[1], lc[2]);
        if !sub.tiles.get(bit) {
            if s.level + l == 0 {
                // The tile holding implicitTiling is the tree's root: a tree without it
                // would silently drop the tile's content and everything below.
                let uri = implicit::expand(&ctx.subtree_uri, s);
                return Err(fmt(
                    &ctx.file_path,
                    format!(
                        "implicit tiling: subtree {uri} says its root tile is not available \
                         (tileAvailability bit 0)"
                    ),
                ));
            }
            return Ok(());
        }
        let c = ImplicitCoord {
            root: ctx.k,
            level: s.level + l,
            x: (s.x << l) + lc[0],
            y: (s.y << l) + lc[1],
            z: (s.z << l) + lc[2],
        };
        let index = if c.level == 0 {
            ctx.root_tile
        } else {
            if self.tiles.len() >= MAX_TILES {
                return Err(fmt(&ctx.file_path, format!("more than {MAX_TILES} tiles")));
            }
            let root = &self.tiles[ctx.root_tile];
            let volume = match sub.volume(bit)? {
                Some(v) => v,
                None => implicit::subdivide(&ctx.basis, ctx.scheme, &c),
            };
            let tile = Tile {
                file: ctx.file,
                pointer: root.pointer.clone(),
                parent: Some(parent),
                children: vec![],
                depth: root.depth + c.level as usize,
                geometric_error: root.geometric_error / (1u64 << c.level) as f64,
                refine: root.refine,
                volume,
                content_volumes: vec![],
                local: root.local,
                contents: vec![],
                implicit: None,
            };
            let i = self.tiles.len();
            self.tiles.push(tile);
            self.tiles[parent].children.push(i);
            i
        };
        self.tiles[index].implicit = Some(c);
        if c.level == 0
            && let Some(v) = sub.volume(bit)?
        {
            self.tiles[index].volume = v;
        }
        for (i, (template, cptr)) in ctx.contents.iter().enumerate() {
            if !sub.contents.get(i).is_some_and(|b| b.get(bit)) {
                continue;
            }
            let uri = implicit::expand(template, &c);
            let at = (
                ctx.file_path.as_path(),
                ctx.file_dir.as_path(),
                ctx.file_rel_dir.as_str(),
            );
            if let Some((_, p)) = self.content(index, at, cptr.clone(), &uri, None, Some(i))? {
                return Err(fmt(
                    &p,
                    "an external tileset as implicit content is not read",
                ));
            }
        }
        if c.level + 1 >= ctx.available_levels {
            return Ok(());
        }
        for child in 0..ctx.scheme_children() {
            let nc = [
                2 * lc[0] + (child & 1),
                2 * lc[1] + ((child >> 1) & 1),
                2 * lc[2] + ((child >> 2) & 1),
            ];
            if l + 1 < ctx.subtree_levels {
                self.implicit_tile(ctx, sub, s, l + 1, nc, index)?;
                continue;
            }
            if !sub
                .children
                .get(implicit::morton(ctx.scheme, nc[0], nc[1], nc[2]))
            {
                continue;
            }
            let sl = ctx.subtree_levels;
            let at = ImplicitCoord {
                root: ctx.k,
                level: s.level + sl,
                x: (s.x << sl) + nc[0],
                y: (s.y << sl) + nc[1],
                z: (s.z << sl) + nc[2],
            };
            let child_sub = self.subtree(ctx, &at)?;
            self.implicit_tile(ctx, &child_sub, &at, 0, [0; 3], index)?;
        }
        Ok(())
    }
}

impl ImplicitCtx {
    fn scheme_children(&self) -> u64 {
        match self.scheme {
            Scheme::Quadtree => 4,
            Scheme::Octree => 8,
        }
    }
}

/// `mesh` with every point mapped by `m` (f64) and re-expressed relative to `origin`.
pub(super) fn transform_mesh(mesh: &Mesh, m: &DMat4, origin: [f64; 3]) -> Mesh {
    let o = DVec3::from_array(mesh.origin);
    let no = DVec3::from_array(origin);
    let normal_m = DMat3::from_mat4(*m).inverse().transpose();
    let mut out = mesh.clone();
    out.origin = origin;
    for p in &mut out.primitives {
        for v in &mut p.positions {
            let q = m.transform_point3(o + DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)) - no;
            *v = [q.x as f32, q.y as f32, q.z as f32];
        }
        if let Some(ns) = &mut p.normals {
            for n in ns {
                let q = (normal_m * DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64))
                    .normalize_or_zero();
                *n = [q.x as f32, q.y as f32, q.z as f32];
            }
        }
    }
    out
}

/// `mesh` re-expressed relative to `origin` (f64, then f32 again), as [`merge`] does with
/// a mesh whose origin is not the first one's; the mesh itself when it already is.
pub fn reorigin(mesh: Mesh, origin: [f64; 3]) -> Mesh {
    if mesh.origin == origin {
        mesh
    } else {
        transform_mesh(&mesh, &DMat4::IDENTITY, origin)
    }
}

/// Concatenates meshes that share a frame into one (identical images and materials kept
/// once, the rest renumbered).
/// Meshes with another origin than the first are re-expressed relative to it.
pub fn merge(meshes: Vec<Mesh>) -> Mesh {
    let mut out = Mesh::default();
    let Some(first) = meshes.first() else {
        return out;
    };
    out.origin = first.origin;
    for mut m in meshes {
        if m.origin != out.origin {
            m = transform_mesh(&m, &DMat4::IDENTITY, out.origin);
        }
        // Tiles often share textures and materials: keep one copy of each.
        let images: Vec<usize> = m
            .images
            .into_iter()
            .map(|img| match out.images.iter().position(|o| *o == img) {
                Some(i) => i,
                None => {
                    out.images.push(img);
                    out.images.len() - 1
                }
            })
            .collect();
        let materials: Vec<usize> = m
            .materials
            .into_iter()
            .map(|mut mat| {
                if let Some(t) = &mut mat.base_color_texture {
                    t.image = images[t.image];
                }
                match out.materials.iter().position(|o| *o == mat) {
                    Some(i) => i,
                    None => {
                        out.materials.push(mat);
                        out.materials.len() - 1
                    }
                }
            })
            .collect();
        for mut p in m.primitives {
            p.material = p.material.map(|i| materials[i]);
            out.primitives.push(p);
        }
    }
    out
}

/// The finest level of detail of a tileset as one scene-frame mesh (what `bev-render`
/// renders); its `extras` record the tileset and its frame.
pub fn load_finest(path: &Path, up: Option<UpAxis>, limits: &MeshLimits) -> Result<Mesh> {
    let ts = Tileset::open(path)?;
    let refs = ts.finest_contents();
    if refs.is_empty() {
        return Err(fmt(&ts.path, "the tileset has no mesh content"));
    }
    let meshes = refs
        .iter()
        .map(|&r| ts.load_content(r, up, limits))
        .collect::<Result<Vec<_>>>()?;
    let mut mesh = merge(meshes);
    if mesh.triangle_count() as u64 > limits.max_triangles {
        return Err(Error::Limit {
            path: ts.path.clone(),
            what: "triangles",
            value: mesh.triangle_count() as u64,
            limit: limits.max_triangles,
        });
    }
    mesh.extras = Some(json!({
        "deocclude_tileset": {
            "tiles": ts.tiles.len(),
            "contents_merged": refs.len(),
            "frame": ts.frame.to_json(),
        }
    }));
    Ok(mesh)
}

impl Tileset {
    /// Reads a tileset (`tileset.json`, any `.json`, or a folder holding `tileset.json`)
    /// and checks every content file's type; contents are read later.
    pub fn open(path: &Path) -> Result<Tileset> {
        let path = tileset_file(path);
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| Error::invalid(format!("{}: not a file", path.display())))?;
        let mut b = Builder {
            files: vec![],
            tiles: vec![],
            carried: vec![],
            implicit: vec![],
        };
        b.open_file(name, &path)?;
        let root_json = &b.files[0].json["root"];
        let root_transform = match root_json.get("transform") {
            Some(t) => DMat4::from_cols_array(&numbers(t, "transform", &path, "/root")?),
            None => DMat4::IDENTITY,
        };
        if root_transform.determinant().abs() < 1e-12 {
            return Err(fmt(&path, "/root: transform is singular"));
        }
        let up = match b.files[0]
            .json
            .pointer("/asset/gltfUpAxis")
            .and_then(|v| v.as_str())
        {
            None | Some("Y") | Some("y") => UpAxis::Y,
            Some("Z") | Some("z") => UpAxis::Z,
            Some(o) => {
                return Err(fmt(
                    &path,
                    format!("asset.gltfUpAxis {o:?} is not supported (Y or Z)"),
                ));
            }
        };
        b.tile(
            0,
            &path,
            "/root".into(),
            None,
            DMat4::IDENTITY,
            Refine::Replace,
            0,
            0,
            true,
        )?;
        let frame = if is_enu(&root_transform) {
            Frame {
                ecef_from_scene: Some(root_transform),
                scene_from_root: DMat4::IDENTITY,
            }
        } else {
            let c = volume_centre_ecef(&b.tiles[0].volume, &root_transform);
            if c.length() < 1e5 {
                // Not on the Earth: a local tileset, its own frame is the scene frame.
                Frame {
                    ecef_from_scene: None,
                    scene_from_root: root_transform,
                }
            } else {
                let (lat, lon, _) = ecef_to_geodetic(c);
                let enu = enu_frame(geodetic_to_ecef(lat, lon, 0.0));
                Frame {
                    ecef_from_scene: Some(enu),
                    scene_from_root: enu.inverse() * root_transform,
                }
            }
        };
        Ok(Tileset {
            path,
            dir,
            files: b.files,
            tiles: b.tiles,
            root_transform,
            frame,
            up,
            carried: b.carried,
            implicit: b.implicit,
        })
    }

    /// Every mesh content, in tile order.
    pub fn contents(&self) -> Vec<ContentRef> {
        self.tiles
            .iter()
            .enumerate()
            .flat_map(|(t, tile)| (0..tile.contents.len()).map(move |c| (t, c)))
            .collect()
    }

    /// The contents shown at the finest level of detail: those of leaf tiles and of tiles
    /// whose children add to them (`ADD`).
    pub fn finest_contents(&self) -> Vec<ContentRef> {
        self.contents()
            .into_iter()
            .filter(|&(t, _)| {
                let tile = &self.tiles[t];
                tile.children.is_empty() || tile.refine == Refine::Add
            })
            .collect()
    }

    /// Scene frame ← tile frame.
    pub fn scene_from_tile(&self, tile: usize) -> DMat4 {
        self.frame.scene_from_root * self.tiles[tile].local
    }

    /// ECEF (or the tileset's own frame when not georeferenced) ← tile frame.
    pub fn world_from_tile(&self, tile: usize) -> DMat4 {
        self.root_transform * self.tiles[tile].local
    }

    /// Reads one content into the scene frame.
    pub fn load_content(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
    ) -> Result<Mesh> {
        self.load_content_with(r, up, limits, false).map(|(m, _)| m)
    }

    /// [`Tileset::load_content`] without decoding the images embedded in a GLB (or
    /// b3dm): each becomes a 1 × 1 placeholder, and its width and height, read from the
    /// image header, are returned by image index. Geometry, materials and extras are
    /// exactly `load_content`'s. For what needs a content's extent and texel sizes but
    /// not its texels (e.g. planning a render of a whole tileset); content whose images
    /// are not all embedded is read in full (then the sizes are the decoded ones).
    pub fn load_content_geometry(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
    ) -> Result<(Mesh, ImageSizes)> {
        self.load_content_with(r, up, limits, true)
    }

    fn load_content_with(
        &self,
        r: ContentRef,
        up: Option<UpAxis>,
        limits: &MeshLimits,
        geometry_only: bool,
    ) -> Result<(Mesh, ImageSizes)> {
        let c = &self.tiles[r.0].contents[r.1];
        let up = up.unwrap_or(self.up);
        let limit = limits.max_buffer_bytes.saturating_add(MAX_JSON_BYTES);
        let (bytes, rtc) = match c.kind {
            ContentKind::Glb | ContentKind::Gltf => {
                (fsx::read_limited(&c.path, limit, "file size")?, None)
            }
            ContentKind::B3dm => {
                let bytes = fsx::read_limited(&c.path, limit, "file size")?;
                let (glb, rtc) = unwrap_b3dm(&bytes, &c.path)?;
                (glb.to_vec(), rtc)
            }
        };
        let (bytes, sizes) = match geometry_only.then(|| placeholder_images(&bytes)).flatten() {
            Some((b, sizes)) => (b, Some(sizes)),
            None => (bytes, None),
        };
        // A GLB placed by a large root-node translation (content in ECEF without
        // RTC_CENTER) would put the vertical part into f32 positions (the mesh origin
        // takes only the horizontal part): take it out and apply it here, in f64.
        let (mesh, lift) = match strip_root_translation(&bytes, up) {
            Some((b, t)) => (
                gltf_read::load_from_bytes(&b, &c.path, up, limits)?,
                Some(t),
            ),
            None => (
                gltf_read::load_from_bytes(&bytes, &c.path, up, limits)?,
                None,
            ),
        };
        let mut m = self.scene_from_tile(r.0);
        if let Some(t) = rtc {
            m *= DMat4::from_translation(t);
        }
        if let Some(t) = lift {
            m *= DMat4::from_translation(t);
        }
        let sizes = sizes.unwrap_or_else(|| {
            mesh.images
                .iter()
                .map(|i| (i.image.width(), i.image.height()))
                .collect()
        });
        if is_identity(&m) {
            return Ok((mesh, sizes));
        }
        Ok((transform_mesh(&mesh, &m, [0.0; 3]), sizes))
    }
}
