// C shim over TetGen 1.5 (Debian libtet1.5-dev). Every failure becomes a return code and a
// message; nothing here prints, aborts or lets an exception cross into Rust.
//
// Ownership: inputs are allocated with new[] (tetgenio's destructor delete[]s every non-null
// list); outputs are copied into a heap result that Rust frees with hb_tet_free.
#define TETLIBRARY
#include <tetgen.h>

#include <cstdio>
#include <cstring>
#include <new>
#include <vector>

struct HbTetResult {
  std::vector<double> points;  // (N, 3)
  std::vector<int> tets;       // (T, 4)
  int code;                    // 0 ok, else the TetGen exit code or a shim code
  char message[256];
};

static void set_msg(HbTetResult *r, int code, const char *msg) {
  r->code = code;
  std::snprintf(r->message, sizeof(r->message), "%s", msg);
}

static void fill_input(tetgenio &in, const double *points, int npoints, const int *tris,
                       int ntris) {
  in.firstnumber = 0;
  in.numberofpoints = npoints;
  in.pointlist = new REAL[3 * (size_t)npoints];
  std::memcpy(in.pointlist, points, sizeof(double) * 3 * (size_t)npoints);
  in.numberoffacets = ntris;
  in.facetlist = new tetgenio::facet[ntris];
  in.facetmarkerlist = nullptr;
  for (int f = 0; f < ntris; ++f) {
    tetgenio::facet *fa = &in.facetlist[f];
    tetgenio::init(fa);
    fa->numberofpolygons = 1;
    fa->polygonlist = new tetgenio::polygon[1];
    tetgenio::polygon *p = &fa->polygonlist[0];
    tetgenio::init(p);
    p->numberofvertices = 3;
    p->vertexlist = new int[3];
    p->vertexlist[0] = tris[3 * f];
    p->vertexlist[1] = tris[3 * f + 1];
    p->vertexlist[2] = tris[3 * f + 2];
  }
}

static const char *code_message(int code) {
  switch (code) {
    case 1: return "TetGen ran out of memory";
    case 2: return "TetGen hit an internal error";
    case 3: return "the surface intersects itself";
    case 4: return "the surface has a very small feature (below TetGen's tolerance)";
    case 5: return "the surface has two very close facets";
    case 10: return "TetGen rejected the input";
    default: return "TetGen failed";
  }
}

extern "C" int hb_tet_override_present();

extern "C" {

// Tetrahedralises a closed triangle surface. `switches` must already be validated by the caller
// (it gets `z` and `Q` appended here). Returns a result that must be freed with hb_tet_free;
// null only when even the result could not be allocated.
HbTetResult *hb_tetrahedralize(const char *switches, const double *points, int npoints,
                               const int *tris, int ntris) {
  HbTetResult *r = new (std::nothrow) HbTetResult();
  if (!r) return nullptr;
  r->code = 0;
  r->message[0] = 0;
  // Keeps terminate_override.cpp (our terminatetetgen) linked in.
  if (hb_tet_override_present() != 1) {
    set_msg(r, 103, "the terminatetetgen override is missing");
    return r;
  }
  try {
    tetgenio in, out;
    fill_input(in, points, npoints, tris, ntris);
    std::vector<char> sw(switches, switches + std::strlen(switches));
    sw.push_back('z');
    sw.push_back('Q');
    sw.push_back(0);
    tetrahedralize(sw.data(), &in, &out);
    if (out.numberofcorners != 4 && out.numberoftetrahedra > 0) {
      set_msg(r, 101, "TetGen returned elements that are not linear tetrahedra");
      return r;
    }
    r->points.assign(out.pointlist, out.pointlist + 3 * (size_t)out.numberofpoints);
    r->tets.assign(out.tetrahedronlist, out.tetrahedronlist + 4 * (size_t)out.numberoftetrahedra);
  } catch (int code) {
    set_msg(r, code, code_message(code));
  } catch (std::bad_alloc &) {
    set_msg(r, 1, code_message(1));
  } catch (...) {
    set_msg(r, 100, "TetGen threw an unknown exception");
  }
  return r;
}

// Counts the self-intersecting triangles of a surface with TetGen's `d` switch (detection only,
// no meshing). Returns the count (>= 0) or -code on failure.
int hb_tet_self_intersections(const double *points, int npoints, const int *tris, int ntris) {
  if (hb_tet_override_present() != 1) return -103;
  try {
    tetgenio in, out;
    fill_input(in, points, npoints, tris, ntris);
    char sw[] = "pdzQ";
    tetrahedralize(sw, &in, &out);
    return out.numberoftrifaces;
  } catch (int code) {
    return code > 0 ? -code : -100;
  } catch (...) {
    return -100;
  }
}

int hb_tet_code(const HbTetResult *r) { return r->code; }
const char *hb_tet_message(const HbTetResult *r) { return r->message; }
int hb_tet_npoints(const HbTetResult *r) { return (int)(r->points.size() / 3); }
int hb_tet_ntets(const HbTetResult *r) { return (int)(r->tets.size() / 4); }
const double *hb_tet_points(const HbTetResult *r) { return r->points.data(); }
const int *hb_tet_tets(const HbTetResult *r) { return r->tets.data(); }
void hb_tet_free(HbTetResult *r) { delete r; }

}  // extern "C"
