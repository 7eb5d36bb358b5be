//! `Rig::evaluate` and `Rig::deform` allocate nothing once the workspace exists (a counting
//! global allocator in this test binary).
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rig::runtime::RigWorkspace;
use rig::{
    Channel, Controller, Dof, HelperBone, Joint, Mesh, PolyTerm, Rig, Skeleton, SparseWeights,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static A: Counting = Counting;

#[test]
fn evaluate_and_deform_allocate_nothing() {
    let j = |name: &str, parent, y| Joint {
        name: name.into(),
        parent,
        translation: Vector3::new(0.0, y, 0.0),
        orient: UnitQuaternion::identity(),
    };
    let rig = Rig {
        skeleton: Skeleton {
            joints: vec![j("hip", None, 1.0), j("knee", Some(0), -0.5)],
            dofs: vec![
                Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
                Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
            ],
        },
        bind: Mesh {
            positions: (0..50).map(|i| Vector3::new(0.05, 1.0 - 0.02 * i as f64, 0.0)).collect(),
            triangles: vec![],
        },
        helpers: vec![HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: Isometry3::translation(0.05, 0.5, 0.0),
        }],
        weights: SparseWeights {
            influences: 3,
            bones: (0..50).flat_map(|_| [0u32, 1, 2]).collect(),
            weights: (0..50).flat_map(|_| [0.5, 0.3, 0.2]).collect(),
        },
        controllers: vec![Controller {
            terms: vec![PolyTerm::Linear { d: 1 }, PolyTerm::Cross { a: 0, b: 1 }],
            coefficients: vec![[0.01, 0.0, 0.0, 0.2, 0.0, 0.0], [0.0, 0.02, 0.0, 0.0, 0.1, 0.0]],
            log_scale: Vec::new(),
        }],
        dynamics: Vec::new(),
    };
    rig.validate().unwrap();
    let mut ws = RigWorkspace::new(&rig);
    let mut hs = vec![Isometry3::identity(); 1];
    let mut out = vec![Vector3::zeros(); 50];
    let before = ALLOCS.load(Ordering::SeqCst);
    for k in 0..100 {
        let pose = [0.01 * k as f64, 3.0 - 0.05 * k as f64]; // partly outside the limits
        rig.evaluate(&pose, &mut ws, &mut hs).unwrap();
        rig.deform(&pose, &mut ws, &mut out).unwrap();
    }
    let after = ALLOCS.load(Ordering::SeqCst);
    assert_eq!(after - before, 0, "allocations during evaluate/deform");
    assert!(out.iter().all(|p| p.iter().all(|x| x.is_finite())));
}
