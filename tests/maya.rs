//! The Maya script (`export --maya rig.mel`) read back by an independent reader written here
//! (it does not call `rig::io::maya`): it parses the subset of MEL the exporter writes (joint
//! creation, parent, translate / jointOrient / rotate / rotateOrder, the mesh's `.vt`, `.ed`,
//! `.fc`, the skinCluster's influences, weightList, bindPreMatrix and geomMatrix, and the
//! expressions, run by a tiny evaluator of the MEL expression subset), rebuilds the deformation
//! with Maya's semantics (joint matrix `T * jointOrient * R(rotate in its rotate order)`,
//! skinCluster `v' = sum_j w_ij v G P_j M_j` with row vectors, centimetres) and compares it with
//! `Rig::deform` within 1e-5 of the mesh height at 20 random poses within the DOF limits, on a
//! hand-built rig with large helper rotations and on a rig fitted by `helperbones run`.
mod common;
#[path = "../rig/tests/export_support/mod.rs"]
mod export_support;

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rig::model::{Controller, PolyTerm, Rig};
use rig::runtime::RigWorkspace;
use std::collections::HashMap;
use std::io::Write;

fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

// ---------------------------------------------------------------------------------------------
// The reader: statements, tokens, the scene they build.

/// A joint of the scene: attributes in Maya's UI units (cm, degrees).
#[derive(Clone, Debug, Default)]
struct MJoint {
    parent: Option<String>,
    translate: [f64; 3],
    joint_orient: [f64; 3],
    rotate: [f64; 3],
    rotate_order: usize,
}

#[derive(Debug, Default)]
struct Skin {
    name: String,
    influences: Vec<String>,
    geometry: String,
    max_influences: usize,
    /// Per vertex: influence index -> weight.
    weights: Vec<HashMap<usize, f64>>,
    bind_pre: HashMap<usize, Matrix4<f64>>,
    geom: Option<Matrix4<f64>>,
}

#[derive(Debug, Default)]
struct Scene {
    joints: HashMap<String, MJoint>,
    /// Joints in creation order (parents first, as a script must create them).
    order: Vec<String>,
    transforms: Vec<String>,
    shape: Option<(String, String)>,
    vertices: Vec<Vector3<f64>>,
    edges: Vec<[usize; 2]>,
    faces: Vec<Vec<i64>>,
    skin: Option<Skin>,
    expressions: Vec<(String, String)>,
    units: bool,
}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Word(String),
    Str(String),
}

fn tokens(stmt: &str) -> Vec<Tok> {
    let mut out = Vec::new();
    let c: Vec<char> = stmt.chars().collect();
    let mut i = 0;
    while i < c.len() {
        if c[i].is_whitespace() {
            i += 1;
        } else if c[i] == '"' {
            let mut s = String::new();
            i += 1;
            while c[i] != '"' {
                if c[i] == '\\' {
                    i += 1;
                    s.push(match c[i] {
                        'n' => '\n',
                        x => x,
                    });
                } else {
                    s.push(c[i]);
                }
                i += 1;
            }
            i += 1;
            out.push(Tok::Str(s));
        } else {
            let mut s = String::new();
            while i < c.len() && !c[i].is_whitespace() && c[i] != '"' {
                s.push(c[i]);
                i += 1;
            }
            out.push(Tok::Word(s));
        }
    }
    out
}

fn word(t: &Tok) -> &str {
    match t {
        Tok::Word(w) => w,
        Tok::Str(s) => panic!("expected a word, found the string {s:?}"),
    }
}

fn string(t: &Tok) -> &str {
    match t {
        Tok::Str(s) => s,
        Tok::Word(w) => panic!("expected a string, found {w:?}"),
    }
}

fn num(t: &Tok) -> f64 {
    word(t).parse().unwrap_or_else(|e| panic!("{t:?} is not a number: {e}"))
}

/// `a:b` or `a` inside `[...]`.
fn range(s: &str) -> (usize, usize) {
    match s.split_once(':') {
        Some((a, b)) => (a.parse().unwrap(), b.parse().unwrap()),
        None => {
            let a = s.parse().unwrap();
            (a, a)
        }
    }
}

/// `node.attr[idx].sub[idx]` -> (node, [(attr, index)]).
fn plug(p: &str) -> (String, Vec<(String, Option<String>)>) {
    let mut parts = p.split('.');
    let node = parts.next().unwrap().to_string();
    let attrs = parts
        .map(|a| match a.split_once('[') {
            Some((n, rest)) => (n.to_string(), Some(rest.trim_end_matches(']').to_string())),
            None => (a.to_string(), None),
        })
        .collect();
    (node, attrs)
}

/// Maya's row-vector matrix (16 numbers, row by row) as our column-vector matrix.
fn matrix(vals: &[f64]) -> Matrix4<f64> {
    assert_eq!(vals.len(), 16);
    Matrix4::from_row_slice(vals).transpose()
}

/// Splits the script into statements and runs them on an empty scene.
fn read_script(text: &str) -> Scene {
    let mut sc = Scene::default();
    let mut buf = String::new();
    let mut open_blocks = 0usize;
    let mut lines = text.lines();
    while let Some(raw) = lines.next() {
        let line = raw.trim();
        if buf.is_empty() {
            if line.is_empty() || line.starts_with("//") {
                continue;
            }
            if line == "{" {
                // The influence-order check: queries Maya, changes nothing. Skip the block.
                let mut depth = 1i32;
                for l in lines.by_ref() {
                    let no_strings: String =
                        l.split('"').enumerate().filter(|(k, _)| k % 2 == 0).map(|x| x.1).collect();
                    depth += no_strings.matches('{').count() as i32;
                    depth -= no_strings.matches('}').count() as i32;
                    if depth == 0 {
                        break;
                    }
                }
                assert_eq!(depth, 0, "unclosed block");
                continue;
            }
            if let Some(rest) = line.strip_prefix("if (!`objExists \"") {
                // Created when missing: in an empty scene the block runs.
                let name = rest.split('"').next().unwrap();
                assert!(line.ends_with('{'), "{line}");
                assert!(!sc.joints.contains_key(name), "{name} exists before its creation");
                open_blocks += 1;
                continue;
            }
            if line == "}" {
                assert!(open_blocks > 0, "unbalanced }}");
                open_blocks -= 1;
                continue;
            }
        }
        if !buf.is_empty() {
            buf.push('\n');
        }
        buf.push_str(line);
        // A trailing comment after the statement.
        let complete = {
            let t = buf.rsplit_once("; //").map(|(a, _)| a).unwrap_or(&buf);
            t.trim_end().ends_with(';') || buf.contains("; //")
        };
        if complete {
            let stmt = match buf.rsplit_once("; //") {
                Some((a, _)) => a.to_string(),
                None => buf.trim_end().trim_end_matches(';').to_string(),
            };
            statement(&mut sc, &stmt);
            buf.clear();
        }
    }
    assert!(buf.trim().is_empty(), "unfinished statement: {buf}");
    assert_eq!(open_blocks, 0);
    sc
}

fn statement(sc: &mut Scene, stmt: &str) {
    let t = tokens(stmt);
    let cmd = word(&t[0]);
    match cmd {
        "currentUnit" => {
            let w: Vec<&str> = t[1..].iter().map(word).collect();
            assert_eq!(w, ["-linear", "cm", "-angle", "deg"]);
            sc.units = true;
        }
        "if" => {
            // `if (`objExists "X"`) delete "X"`: nothing to delete in an empty scene.
            assert!(stmt.starts_with("if (`objExists \""), "{stmt}");
            let name = stmt.split('"').nth(1).unwrap();
            assert!(stmt.ends_with(&format!("delete \"{name}\"")), "{stmt}");
            let exists = sc.joints.contains_key(name)
                || sc.transforms.iter().any(|x| x == name)
                || sc.skin.as_ref().is_some_and(|s| s.name == name)
                || sc.expressions.iter().any(|e| e.0 == name);
            assert!(!exists, "{name} would be deleted after the script made it");
        }
        "select" => assert_eq!(word(&t[1]), "-clear"),
        "joint" => {
            assert_eq!(word(&t[1]), "-name");
            let n = string(&t[2]).to_string();
            assert!(sc.joints.insert(n.clone(), MJoint::default()).is_none(), "joint {n} twice");
            sc.order.push(n);
        }
        "parent" => {
            assert_eq!(word(&t[1]), "-relative");
            let (c, p) = (string(&t[2]), string(&t[3]));
            assert!(sc.joints.contains_key(p), "parent {p} of {c} does not exist");
            sc.joints.get_mut(c).unwrap().parent = Some(p.to_string());
        }
        "transformLimits" | "sets" => {}
        "createNode" => {
            let (ty, name) = (word(&t[1]), string(&t[3]));
            assert_eq!(word(&t[2]), "-name");
            match ty {
                "transform" => sc.transforms.push(name.to_string()),
                "mesh" => {
                    assert_eq!(word(&t[4]), "-parent");
                    sc.shape = Some((name.to_string(), string(&t[5]).to_string()));
                }
                _ => panic!("createNode {ty}"),
            }
        }
        "setAttr" => set_attr(sc, &t[1..]),
        "skinCluster" => {
            let mut skin = Skin::default();
            let mut names = Vec::new();
            let mut k = 1;
            while k < t.len() {
                match &t[k] {
                    Tok::Word(f) if f == "-toSelectedBones" => k += 1,
                    Tok::Word(f) if f.starts_with('-') => {
                        let v = &t[k + 1];
                        match f.as_str() {
                            "-name" => skin.name = string(v).to_string(),
                            "-maximumInfluences" => skin.max_influences = num(v) as usize,
                            "-skinMethod" => assert_eq!(word(v), "0", "classic linear"),
                            "-removeUnusedInfluence" => assert_eq!(word(v), "false"),
                            "-bindMethod" | "-normalizeWeights" | "-obeyMaxInfluences" => {}
                            _ => panic!("skinCluster flag {f}"),
                        }
                        k += 2;
                    }
                    Tok::Str(s) => {
                        names.push(s.clone());
                        k += 1;
                    }
                    Tok::Word(w) => panic!("skinCluster argument {w}"),
                }
            }
            skin.geometry = names.pop().unwrap();
            skin.influences = names;
            for n in &skin.influences {
                assert!(sc.joints.contains_key(n), "influence {n} is not a joint");
            }
            assert!(sc.transforms.contains(&skin.geometry));
            // Maya's default bind weights: some weight on some influence of every vertex.
            skin.weights = vec![HashMap::from([(0usize, 1.0)]); sc.vertices.len()];
            sc.skin = Some(skin);
        }
        "skinPercent" => {
            let w: Vec<&Tok> = t[1..].iter().collect();
            assert_eq!(word(w[0]), "-pruneWeights");
            assert!(num(w[1]) >= 1.0, "prune below {} keeps weights", num(w[1]));
            assert_eq!((word(w[2]), word(w[3])), ("-normalize", "false"));
            let skin = sc.skin.as_mut().unwrap();
            assert_eq!((string(w[4]), string(w[5])), (skin.name.as_str(), skin.geometry.as_str()));
            for v in &mut skin.weights {
                v.clear();
            }
        }
        "expression" => {
            let mut name = String::new();
            let mut body = String::new();
            let mut k = 1;
            while k < t.len() {
                match word(&t[k]) {
                    "-name" => name = string(&t[k + 1]).to_string(),
                    "-alwaysEvaluate" => assert_eq!(word(&t[k + 1]), "1"),
                    "-unitConversion" => assert_eq!(string(&t[k + 1]), "all"),
                    "-string" => {
                        // ( "a" + "b" + ... )
                        assert_eq!(word(&t[k + 1]), "(");
                        let mut j = k + 2;
                        loop {
                            body.push_str(string(&t[j]));
                            match word(&t[j + 1]) {
                                "+" => j += 2,
                                ")" => break,
                                w => panic!("expression string: {w}"),
                            }
                        }
                        k = j + 2;
                        continue;
                    }
                    f => panic!("expression flag {f}"),
                }
                k += 2;
            }
            sc.expressions.push((name, body));
        }
        _ => panic!("statement not in the exporter's subset: {stmt}"),
    }
}

fn set_attr(sc: &mut Scene, t: &[Tok]) {
    let mut size = None;
    let mut ty = None;
    let mut target = None;
    let mut vals: Vec<&Tok> = Vec::new();
    let mut k = 0;
    while k < t.len() {
        match &t[k] {
            Tok::Word(f) if f == "-s" => {
                size = Some(num(&t[k + 1]) as usize);
                k += 2;
            }
            Tok::Word(f) if f == "-ch" => k += 2,
            Tok::Word(f) if f == "-type" => {
                ty = Some(string(&t[k + 1]).to_string());
                k += 2;
            }
            Tok::Str(s) if target.is_none() => {
                target = Some(s.clone());
                k += 1;
            }
            x => {
                vals.push(x);
                k += 1;
            }
        }
    }
    let (node, attrs) = plug(&target.expect("setAttr without a plug"));
    let nums = || vals.iter().map(|v| num(v)).collect::<Vec<f64>>();
    if let Some(j) = sc.joints.get_mut(&node) {
        let v = nums();
        match attrs[0].0.as_str() {
            "translate" => j.translate = [v[0], v[1], v[2]],
            "jointOrient" => j.joint_orient = [v[0], v[1], v[2]],
            "rotate" => j.rotate = [v[0], v[1], v[2]],
            "rotateOrder" => j.rotate_order = v[0] as usize,
            "segmentScaleCompensate" => assert_eq!(v, [0.0]),
            a => panic!("joint attribute {a}"),
        }
        return;
    }
    if sc.shape.as_ref().is_some_and(|s| s.0 == node) {
        let (attr, idx) = &attrs[0];
        let Some(idx) = idx else {
            // `-s N ".vt"`: the size only.
            assert!(size.is_some() && vals.is_empty());
            return;
        };
        let (a, b) = range(idx);
        match attr.as_str() {
            "vt" => {
                let v = nums();
                assert_eq!(v.len(), 3 * (b - a + 1));
                assert_eq!(sc.vertices.len(), a, "vertex ranges in order");
                sc.vertices.extend(v.chunks(3).map(|p| Vector3::new(p[0], p[1], p[2])));
            }
            "ed" => {
                let v = nums();
                assert_eq!(v.len(), 3 * (b - a + 1));
                assert_eq!(sc.edges.len(), a);
                sc.edges.extend(v.chunks(3).map(|e| [e[0] as usize, e[1] as usize]));
            }
            "fc" => {
                assert_eq!(ty.as_deref(), Some("polyFaces"));
                assert_eq!(sc.faces.len(), a);
                let mut k = 0;
                while k < vals.len() {
                    assert_eq!(word(vals[k]), "f");
                    let n = num(vals[k + 1]) as usize;
                    sc.faces.push((0..n).map(|m| num(vals[k + 2 + m]) as i64).collect());
                    k += 2 + n;
                }
                assert_eq!(sc.faces.len(), b + 1);
            }
            _ => panic!("mesh attribute {attr}"),
        }
        return;
    }
    let skin = sc.skin.as_mut().unwrap_or_else(|| panic!("setAttr on unknown node {node}"));
    assert_eq!(node, skin.name);
    match attrs[0].0.as_str() {
        "normalizeWeights" | "maintainMaxInfluences" => {}
        "wl" => {
            let i: usize = attrs[0].1.as_ref().unwrap().parse().unwrap();
            assert_eq!(attrs[1].0, "w");
            let (a, b) = range(attrs[1].1.as_ref().unwrap());
            let v = nums();
            assert_eq!(v.len(), b - a + 1);
            assert_eq!(size, Some(v.len()));
            for (j, x) in (a..=b).zip(v) {
                skin.weights[i].insert(j, x);
            }
        }
        "bindPreMatrix" => {
            assert_eq!(ty.as_deref(), Some("matrix"));
            let j: usize = attrs[0].1.as_ref().unwrap().parse().unwrap();
            skin.bind_pre.insert(j, matrix(&nums()));
        }
        "geomMatrix" => skin.geom = Some(matrix(&nums())),
        a => panic!("skinCluster attribute {a}"),
    }
}

// ---------------------------------------------------------------------------------------------
// The MEL expression subset: float locals, + - * /, parentheses, functions, attributes.

struct Eval<'a> {
    src: &'a [char],
    at: usize,
    locals: &'a HashMap<String, f64>,
    joints: &'a HashMap<String, MJoint>,
}

fn attr_index(attr: &str) -> (usize, usize) {
    match attr {
        "translateX" => (0, 0),
        "translateY" => (0, 1),
        "translateZ" => (0, 2),
        "rotateX" => (1, 0),
        "rotateY" => (1, 1),
        "rotateZ" => (1, 2),
        _ => panic!("attribute {attr} not in the subset"),
    }
}

fn read_attr(joints: &HashMap<String, MJoint>, p: &str) -> f64 {
    let (node, attr) = p.split_once('.').unwrap();
    let j = joints.get(node).unwrap_or_else(|| panic!("expression reads unknown {node}"));
    let (k, c) = attr_index(attr);
    if k == 0 {
        j.translate[c]
    } else {
        j.rotate[c]
    }
}

impl Eval<'_> {
    fn ws(&mut self) {
        while self.at < self.src.len() && self.src[self.at].is_whitespace() {
            self.at += 1;
        }
    }
    fn peek(&mut self) -> Option<char> {
        self.ws();
        self.src.get(self.at).copied()
    }
    fn eat(&mut self, c: char) {
        assert_eq!(self.peek(), Some(c), "at {}", self.at);
        self.at += 1;
    }
    fn ident(&mut self) -> String {
        let mut s = String::new();
        while let Some(&c) = self.src.get(self.at) {
            if c.is_ascii_alphanumeric() || c == '_' || c == '.' || c == '$' {
                s.push(c);
                self.at += 1;
            } else {
                break;
            }
        }
        s
    }
    fn expr(&mut self) -> f64 {
        let mut v = self.term();
        loop {
            match self.peek() {
                Some('+') => {
                    self.at += 1;
                    v += self.term();
                }
                Some('-') => {
                    self.at += 1;
                    v -= self.term();
                }
                _ => return v,
            }
        }
    }
    fn term(&mut self) -> f64 {
        let mut v = self.unary();
        loop {
            match self.peek() {
                Some('*') => {
                    self.at += 1;
                    v *= self.unary();
                }
                Some('/') => {
                    self.at += 1;
                    v /= self.unary();
                }
                _ => return v,
            }
        }
    }
    fn unary(&mut self) -> f64 {
        if self.peek() == Some('-') {
            self.at += 1;
            return -self.unary();
        }
        self.primary()
    }
    fn primary(&mut self) -> f64 {
        match self.peek() {
            Some('(') => {
                self.at += 1;
                let v = self.expr();
                self.eat(')');
                v
            }
            Some(c) if c.is_ascii_digit() || c == '.' => {
                let mut s = String::new();
                while let Some(&c) = self.src.get(self.at) {
                    let exp_sign = (c == '-' || c == '+') && s.ends_with('e');
                    if c.is_ascii_digit() || c == '.' || c == 'e' || exp_sign {
                        s.push(c);
                        self.at += 1;
                    } else {
                        break;
                    }
                }
                s.parse().unwrap_or_else(|e| panic!("number {s}: {e}"))
            }
            Some('$') => {
                let n = self.ident();
                *self.locals.get(&n).unwrap_or_else(|| panic!("undeclared {n}"))
            }
            Some(_) => {
                let n = self.ident();
                if n.contains('.') {
                    return read_attr(self.joints, &n);
                }
                self.eat('(');
                let mut args = vec![self.expr()];
                while self.peek() == Some(',') {
                    self.at += 1;
                    args.push(self.expr());
                }
                self.eat(')');
                let one = |f: fn(f64) -> f64| {
                    assert_eq!(args.len(), 1, "{n}");
                    f(args[0])
                };
                match n.as_str() {
                    "sin" => one(f64::sin),
                    "cos" => one(f64::cos),
                    "asin" => one(f64::asin),
                    "acos" => one(f64::acos),
                    "sqrt" => one(f64::sqrt),
                    "abs" => one(f64::abs),
                    "deg_to_rad" => one(f64::to_radians),
                    "rad_to_deg" => one(f64::to_degrees),
                    "atan2" => {
                        assert_eq!(args.len(), 2);
                        args[0].atan2(args[1])
                    }
                    _ => panic!("function {n} not in the subset"),
                }
            }
            None => panic!("expression ends early"),
        }
    }
}

/// Runs one expression body on the scene's joints; returns its locals.
fn run_expression(body: &str, joints: &mut HashMap<String, MJoint>) -> HashMap<String, f64> {
    let mut locals = HashMap::new();
    for stmt in body.split(';').map(str::trim).filter(|s| !s.is_empty()) {
        let (lhs, rhs) = stmt.split_once('=').unwrap_or_else(|| panic!("statement {stmt}"));
        let src: Vec<char> = rhs.chars().collect();
        let mut ev = Eval { src: &src, at: 0, locals: &locals, joints: &*joints };
        let v = ev.expr();
        ev.ws();
        assert_eq!(ev.at, src.len(), "trailing text in {stmt}");
        let lhs = lhs.trim();
        if let Some(var) = lhs.strip_prefix("float ") {
            let var = var.trim();
            assert!(var.starts_with('$'));
            locals.insert(var.to_string(), v);
        } else {
            let (node, attr) = lhs.split_once('.').unwrap();
            let j = joints.get_mut(node).unwrap_or_else(|| panic!("expression writes {node}"));
            let (k, c) = attr_index(attr);
            if k == 0 {
                j.translate[c] = v;
            } else {
                j.rotate[c] = v;
            }
        }
    }
    locals
}

// ---------------------------------------------------------------------------------------------
// Maya's semantics.

fn axis_rot(axis: usize, deg: f64) -> Matrix3<f64> {
    let a = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()][axis];
    *Rotation3::from_axis_angle(&a, deg.to_radians()).matrix()
}

/// `R(rotate)` for Maya's rotate order (0 xyz, 1 yzx, 2 zxy, 3 xzy, 4 yxz, 5 zyx: the first
/// letter is applied first), column vectors.
fn rotate_matrix(r: [f64; 3], order: usize) -> Matrix3<f64> {
    let seq: [usize; 3] = match order {
        0 => [0, 1, 2],
        1 => [1, 2, 0],
        2 => [2, 0, 1],
        3 => [0, 2, 1],
        4 => [1, 0, 2],
        5 => [2, 1, 0],
        _ => panic!("rotate order {order}"),
    };
    let mut m = Matrix3::identity();
    for &a in &seq {
        m = axis_rot(a, r[a]) * m;
    }
    m
}

fn homogeneous(r: Matrix3<f64>, t: [f64; 3]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m[(0, 3)] = t[0];
    m[(1, 3)] = t[1];
    m[(2, 3)] = t[2];
    m
}

/// World matrices of every joint: `W = W_parent * T * JO * R` (jointOrient always xyz).
fn world_matrices(sc: &Scene, joints: &HashMap<String, MJoint>) -> HashMap<String, Matrix4<f64>> {
    let mut w: HashMap<String, Matrix4<f64>> = HashMap::new();
    for n in &sc.order {
        let j = &joints[n];
        let local = homogeneous(
            rotate_matrix(j.joint_orient, 0) * rotate_matrix(j.rotate, j.rotate_order),
            j.translate,
        );
        let m = match &j.parent {
            Some(p) => w[p] * local,
            None => local,
        };
        w.insert(n.clone(), m);
    }
    w
}

/// The script's mesh deformed at `pose` (radians), in metres; also the expressions' locals.
fn maya_deform(
    sc: &Scene,
    rig: &Rig,
    pose: &[f64],
) -> (Vec<Vector3<f64>>, Vec<HashMap<String, f64>>) {
    let mut joints = sc.joints.clone();
    for (d, name) in rig.skeleton.dof_names().iter().enumerate() {
        let (node, attr) = name.split_once('.').unwrap();
        let (k, c) = attr_index(attr);
        assert_eq!(k, 1);
        joints.get_mut(node).unwrap().rotate[c] = pose[d].to_degrees();
    }
    let locals: Vec<_> =
        sc.expressions.iter().map(|(_, b)| run_expression(b, &mut joints)).collect();
    let world = world_matrices(sc, &joints);
    let skin = sc.skin.as_ref().unwrap();
    let g = skin.geom.unwrap();
    let m: Vec<Matrix4<f64>> =
        skin.influences.iter().enumerate().map(|(j, n)| world[n] * skin.bind_pre[&j] * g).collect();
    let out = sc
        .vertices
        .iter()
        .zip(&skin.weights)
        .map(|(v, ws)| {
            let mut acc = Vector3::zeros();
            for (&j, &x) in ws {
                acc += x * (m[j] * v.push(1.0)).xyz();
            }
            acc / 100.0
        })
        .collect();
    (out, locals)
}

/// Reads the script and checks the scene against the rig: joints, mesh, weights.
fn check_scene(rig: &Rig, text: &str) -> Scene {
    let sc = read_script(text);
    assert!(sc.units, "currentUnit cm / deg");
    let sk = &rig.skeleton;
    let j_count = sk.joint_count();
    assert_eq!(sc.order.len(), j_count + rig.helpers.len());
    for (j, joint) in sk.joints.iter().enumerate() {
        let m = &sc.joints[&joint.name];
        assert_eq!(m.parent.as_deref(), joint.parent.map(|p| sk.joints[p].name.as_str()));
        assert_eq!(m.rotate, [0.0; 3]);
        assert_eq!(sc.order[j], joint.name);
    }
    for hb in &rig.helpers {
        assert_eq!(sc.joints[&hb.name].parent.as_deref(), Some(sk.joints[hb.parent].name.as_str()));
    }
    // The mesh: positions in cm, triangles rebuilt from the edge walk.
    assert_eq!(sc.vertices.len(), rig.bind.vertex_count());
    let h = rig.bind.height();
    for (a, b) in sc.vertices.iter().zip(&rig.bind.positions) {
        assert!((a / 100.0 - b).norm() < 1e-8 * h, "{a} vs {b}");
    }
    assert_eq!(sc.faces.len(), rig.bind.triangle_count());
    for (f, tri) in sc.faces.iter().zip(&rig.bind.triangles) {
        assert_eq!(f.len(), 3);
        let walk: Vec<[usize; 2]> = f
            .iter()
            .map(|&e| {
                if e >= 0 {
                    sc.edges[e as usize]
                } else {
                    let [a, b] = sc.edges[(-e - 1) as usize];
                    [b, a]
                }
            })
            .collect();
        for k in 0..3 {
            assert_eq!(walk[k][1], walk[(k + 1) % 3][0], "face edges must chain");
        }
        let verts: Vec<u32> = walk.iter().map(|e| e[0] as u32).collect();
        assert_eq!(verts, tri.to_vec());
    }
    // The skin: influences in bone order, the weights as fitted, at most K per vertex.
    let skin = sc.skin.as_ref().expect("a skinCluster");
    let bones: Vec<String> = sk
        .joints
        .iter()
        .map(|j| j.name.clone())
        .chain(rig.helpers.iter().map(|h| h.name.clone()))
        .collect();
    assert_eq!(skin.influences, bones);
    assert_eq!(skin.max_influences, rig.weights.influences);
    assert_eq!(skin.bind_pre.len(), bones.len());
    for i in 0..rig.bind.vertex_count() {
        let ws = &skin.weights[i];
        assert!(ws.len() <= rig.weights.influences);
        let sum: f64 = ws.values().sum();
        assert!((sum - 1.0).abs() < 1e-8, "vertex {i}: weights sum to {sum}");
        for (b, x) in rig.weights.vertex(i).filter(|s| s.1 != 0.0) {
            assert!((ws[&(b as usize)] - x).abs() < 1e-8, "vertex {i}, bone {b}");
        }
    }
    assert_eq!(sc.expressions.len(), rig.helpers.len());
    sc
}

/// 20 random poses within the DOF limits: the script's Maya deformation against
/// `Rig::deform`; returns the max deviation / height and the poses.
fn compare(rig: &Rig, sc: &Scene, seed: u64, what: &str) -> (f64, Vec<Vec<f64>>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let h = rig.bind.height();
    let mut ws = RigWorkspace::new(rig);
    let mut ours = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let (mut worst, mut moved) = (0.0f64, 0.0f64);
    let mut poses = Vec::new();
    for _ in 0..20 {
        let pose: Vec<f64> =
            rig.skeleton.dofs.iter().map(|d| rng.random_range(d.lower..=d.upper)).collect();
        rig.deform(&pose, &mut ws, &mut ours).unwrap();
        let (maya, _) = maya_deform(sc, rig, &pose);
        for (i, (a, b)) in maya.iter().zip(&ours).enumerate() {
            worst = worst.max((a - b).norm());
            moved = moved.max((b - rig.bind.positions[i]).norm());
        }
        poses.push(pose);
    }
    assert!(moved > 0.05 * h, "{what}: the poses must move the mesh");
    assert!(worst < 1e-5 * h, "{what}: Maya's deformation is off by {worst} (height {h})");
    say(&format!(
        "{what}: the MEL script read back and deformed with Maya's semantics agrees with \
         Rig::deform at 20 random poses: max deviation {:.2e} of the height (limit 1e-5), \
         largest displacement {:.3} of the height",
        worst / h,
        moved / h
    ));
    (worst / h, poses)
}

/// The deformation with the old first-order map `rotate = w` (as XYZ Euler angles) in place of
/// `exp([w]_x)`: max deviation from `Rig::deform` / height over `poses`.
fn first_order_error(rig: &Rig, poses: &[Vec<f64>]) -> f64 {
    let rest = rig.skeleton.rest_world_transforms();
    let j = rig.skeleton.joint_count();
    let mut ws = RigWorkspace::new(rig);
    let mut ours = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let mut worst = 0.0f64;
    for pose in poses {
        rig.deform(pose, &mut ws, &mut ours).unwrap();
        let mut world = vec![Isometry3::identity(); j];
        rig.skeleton.world_transforms(pose, &mut world).unwrap();
        let mut s: Vec<Isometry3<f64>> = (0..j).map(|b| world[b] * rest[b].inverse()).collect();
        for (h, hb) in rig.helpers.iter().enumerate() {
            let c = rig.controllers[h].channels(pose);
            let local = rest[hb.parent].inverse() * hb.rest;
            let approx = Isometry3::from_parts(
                Translation3::from(local.translation.vector + Vector3::new(c[0], c[1], c[2])),
                local.rotation * rig::skeleton::euler_xyz([c[3], c[4], c[5]]),
            );
            s.push(world[hb.parent] * approx * hb.rest.inverse());
        }
        for i in 0..rig.bind.vertex_count() {
            let u = rig.bind.positions[i];
            let v: Vector3<f64> = rig
                .weights
                .vertex(i)
                .map(|(b, x)| x * (s[b as usize] * nalgebra::Point3::from(u)).coords)
                .sum();
            worst = worst.max((v - ours[i]).norm());
        }
    }
    worst / rig.bind.height()
}

/// The export rig with helper rotations of 0.5 to 1 rad over the DOF ranges.
fn large_rotation_rig() -> Rig {
    let mut r = export_support::rig();
    r.controllers = vec![
        Controller {
            terms: vec![
                PolyTerm::Constant,
                PolyTerm::Linear { d: 2 },
                PolyTerm::Linear { d: 0 },
                PolyTerm::Cross { a: 1, b: 2 },
                PolyTerm::Square { d: 2 },
            ],
            coefficients: vec![
                [0.002, 0.0, 0.0, 0.45, -0.2, 0.3],
                [0.0, 0.012, 0.03, 0.2, 0.1, 0.0],
                [0.01, 0.0, 0.0, 0.0, 0.25, -0.15],
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.4],
                [0.0, -0.005, 0.0, -0.05, 0.0, 0.0],
            ],
            log_scale: Vec::new(),
        },
        Controller {
            terms: vec![PolyTerm::Constant, PolyTerm::Linear { d: 0 }, PolyTerm::Linear { d: 1 }],
            coefficients: vec![
                [0.0, 0.0, -0.01, -0.5, 0.3, 0.35],
                [0.0, 0.02, 0.0, 0.2, 0.0, 0.0],
                [0.015, 0.0, 0.0, 0.0, 0.0, 0.5],
            ],
            log_scale: Vec::new(),
        },
    ];
    r.validate().unwrap();
    r
}

#[test]
fn maya_script_of_hand_built_rig_with_large_rotations_deforms_as_rig() {
    let rig = large_rotation_rig();
    let dir = tempfile::tempdir().unwrap();
    let rig_json = dir.path().join("rig.json");
    rig::io::rig_file::write_rig(&rig_json, &rig).unwrap();
    let mel = dir.path().join("rig.mel");
    let out = common::succeeded(
        common::bin().arg("export").arg(&rig_json).arg("--maya").arg(&mel).output().unwrap(),
        &["export", "rig.json", "--maya", "rig.mel"],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("rig.mel") && stdout.contains("skinCluster"), "{stdout}");
    let text = std::fs::read_to_string(&mel).unwrap();
    let sc = check_scene(&rig, &text);
    let (err, poses) = compare(&rig, &sc, 16, "hand-built rig, |w| 0.5-1 rad");
    // The helper rotations really are large at these poses.
    let norms: Vec<f64> = poses
        .iter()
        .flat_map(|p| {
            rig.controllers.iter().map(|c| {
                let x = c.channels(p);
                Vector3::new(x[3], x[4], x[5]).norm()
            })
        })
        .collect();
    let (lo, hi) = norms.iter().fold((f64::MAX, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(lo > 0.3 && hi > 0.8 && hi < 1.6, "|w| from {lo} to {hi}");
    // The old first-order map fails the bound where the exact expression meets it.
    let first = first_order_error(&rig, &poses);
    assert!(first > 1e-5, "the first-order map is off by only {first:.2e} of the height");
    assert!(first > 100.0 * err);
    say(&format!(
        "|w| from {lo:.2} to {hi:.2} rad; the first-order map rotate = w would be off by {first:.2e} \
         of the height (exact expressions: {err:.2e})"
    ));
    // The expression's Euler angles recompose exp([w]x) (checked on the scene's locals).
    let (_, locals) = maya_deform(&sc, &rig, &poses[0]);
    for l in &locals {
        let w = Vector3::new(l["$wx"], l["$wy"], l["$wz"]);
        let e = [l["$rx"], l["$ry"], l["$rz"]];
        let d = UnitQuaternion::from_scaled_axis(w).angle_to(&rig::skeleton::euler_xyz(e));
        assert!(d < 1e-12, "{d}");
    }
}

#[test]
fn maya_script_of_fitted_rig_deforms_as_rig() {
    // A reduced DragonLeg run: coarse surface, 24 Latin-hypercube poses, 2 helpers.
    let manifest = common::reduced_manifest_without_study();
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("reduced.toml");
    std::fs::write(&m, manifest).unwrap();
    let run = dir.path().join("run");
    common::succeeded(
        common::bin().arg("run").arg(&m).arg("--out").arg(&run).output().unwrap(),
        &["run", "reduced.toml"],
    );
    let rig = rig::io::rig_file::read_rig(&run.join("rig/rig.json")).unwrap();
    assert_eq!(rig.helpers.len(), 2);
    let nonzero: usize = rig.controllers.iter().map(|c| c.nonzeros().iter().sum::<usize>()).sum();
    assert!(nonzero > 0, "the controllers must have terms");
    // The CLI's script is the pipeline's.
    let mel = dir.path().join("fitted.mel");
    let out = common::succeeded(
        common::bin().arg("export").arg(run.join("rig")).arg("--maya").arg(&mel).output().unwrap(),
        &["export", "run/rig", "--maya", "fitted.mel"],
    );
    say(String::from_utf8_lossy(&out.stdout).trim());
    let text = std::fs::read_to_string(&mel).unwrap();
    assert_eq!(text, std::fs::read_to_string(run.join("export/rig.mel")).unwrap());
    let sc = check_scene(&rig, &text);
    compare(
        &rig,
        &sc,
        7,
        &format!(
            "fitted rig (helperbones run, {} vertices, {} helpers, {nonzero} terms)",
            rig.bind.vertex_count(),
            rig.helpers.len()
        ),
    );
}

/// A reader that accepts anything would pass the comparisons trivially only if it also
/// rebuilt nothing: a script with one weight changed must fail them.
#[test]
fn reader_sees_a_wrong_weight() {
    let rig = large_rotation_rig();
    let text = rig::io::maya::mel_script(&rig, &Default::default()).unwrap();
    let good = read_script(&text);
    // Move vertex 30's weights onto the hip alone.
    let mut sc = good;
    let skin = sc.skin.as_mut().unwrap();
    skin.weights[30] = HashMap::from([(0usize, 1.0)]);
    let mut ws = RigWorkspace::new(&rig);
    let mut ours = vec![Vector3::zeros(); rig.bind.vertex_count()];
    let pose = [0.3, 0.2, 1.5];
    rig.deform(&pose, &mut ws, &mut ours).unwrap();
    let (maya, _) = maya_deform(&sc, &rig, &pose);
    let off = (maya[30] - ours[30]).norm();
    assert!(off > 1e-3 * rig.bind.height(), "{off}");
}
