// bond_style deto: E = k g(r - r0) per bond type, for the bond laws of deto_lammps/laws.py.
//
//   bond_style deto LAW A      LAW: harmonic tanh exp-tension-soft exp-compression-soft sinh morse
//                              A:   nonlinearity parameter a (1/length), ignored by harmonic
//   bond_style deto LAW A weights NAME
//                              the stiffness of a bond between atoms i and j is K w_i w_j, K its
//                              type's coefficient and w the per-atom double NAME of a
//                              `fix property/atom NAME ghost yes` (d_NAME or NAME: a name the
//                              fix defines with d_, e.g. d_deto_w); the ghosts' values must be
//                              current, which `ghost yes` makes them from each run's setup on.
//                              One bond type then serves every bond, and no per-bond coefficient
//                              is needed (K w_i w_j is evaluated as (K w_a) w_b, a the end of
//                              smaller atom ID: the same number whichever rank owns the bond)
//   bond_coeff N K R0          K: small-strain bond stiffness (force/length), R0: rest length
//   bond_coeff I*J memory ADDRESS COUNT R0
//                              K of types I..J copied from COUNT = J - I + 1 doubles at ADDRESS in
//                              this process (deto_lammps passes a numpy array's data pointer: the
//                              stiffness of every bond in one memcpy, exactly, with no text to
//                              format or parse; each MPI rank passes its own array)
//
// Every g has g(0) = g'(0) = 0 and g''(0) = 1, so K is the small-strain stiffness of each law
// (note: LAMMPS' own harmonic is E = K (r - r0)^2; here E = K (r - r0)^2 / 2). The formulas
// are those of deto_lammps/laws.py, written to stay accurate at tiny |a delta| and to avoid
// overflow where the law itself stays finite. Loaded with `plugin load bond_detoplugin.so`.

#include "atom.h"
#include "bond.h"
#include "comm.h"
#include "error.h"
#include "force.h"
#include "lammps.h"
#include "memory.h"
#include "neighbor.h"
#include "utils.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

namespace {

enum Law { HARMONIC, TANH, EXP_TENSION_SOFT, EXP_COMPRESSION_SOFT, SINH, MORSE };

const char *law_names[] = {"harmonic", "tanh", "exp-tension-soft", "exp-compression-soft", "sinh", "morse"};
const int n_laws = 6;

// (exp(-x) - 1 + x) from em = expm1(-x): its series below |x| = 1e-3, where em + x cancels
inline double exp_minus_one_plus(double x, double em)
{
  if (std::fabs(x) < 1e-3) return x * x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0)));
  return em + x;
}

// g(delta) and g'(delta) of law LAW with parameter a (ia = 1/a); one exponential per bond
template <int LAW> inline void law_eval(double a, double ia, double d, double &g, double &dg)
{
  const double x = a * d;
  switch (LAW) {
    case TANH: {
      // tanh x = -expm1(-2x) / (2 + expm1(-2x)); ln cosh x by its series below |x| = 0.1
      // (error < 1e-12 relative there), else |x| - ln 2 + log1p(e^-2|x|)
      const double ax = std::fabs(x);
      const double em = std::expm1(-2.0 * ax);
      const double t = -em / (2.0 + em);
      dg = (x < 0.0 ? -t : t) * ia;
      if (ax < 0.1) {
        const double x2 = x * x;
        g = x2 * (0.5 - x2 * (1.0 / 12.0 - x2 * (1.0 / 45.0 - x2 * 17.0 / 2520.0))) * ia * ia;
      } else {
        g = (ax - 0.69314718055994530942 + std::log1p(em + 1.0)) * ia * ia;
      }
      return;
    }
    case EXP_TENSION_SOFT: {
      const double em = std::expm1(-x);
      g = exp_minus_one_plus(x, em) * ia * ia;
      dg = -em * ia;
      return;
    }
    case EXP_COMPRESSION_SOFT: {
      const double em = std::expm1(x);
      g = exp_minus_one_plus(-x, em) * ia * ia;
      dg = em * ia;
      return;
    }
    case SINH: {
      // with em = expm1(x): cosh x - 1 = em^2 / (2 (1 + em)), sinh x = em (2 + em) / (2 (1 + em))
      const double em = std::expm1(x);
      const double h = 0.5 / (1.0 + em);
      g = em * em * h * ia * ia;
      dg = em * (2.0 + em) * h * ia;
      return;
    }
    case MORSE: {
      const double m = -std::expm1(-x);
      g = 0.5 * m * m * ia * ia;
      dg = m * (1.0 - m) * ia;
      return;
    }
    default:
      g = 0.5 * d * d;
      dg = d;
  }
}

}    // namespace

namespace LAMMPS_NS {

class BondDeto : public Bond {
 public:
  BondDeto(LAMMPS *lmp) :
      Bond(lmp), law(HARMONIC), a(1.0), k(nullptr), r0(nullptr), weight_index(-1)
  {
    writedata = 1;
  }

  ~BondDeto() override
  {
    if (allocated) {
      memory->destroy(setflag);
      memory->destroy(k);
      memory->destroy(r0);
    }
  }

  void settings(int narg, char **arg) override
  {
    if (narg != 2 && !(narg == 4 && strcmp(arg[2], "weights") == 0))
      error->all(FLERR, "Illegal bond_style deto command: expected LAW A or LAW A weights NAME");
    law = -1;
    for (int i = 0; i < n_laws; ++i)
      if (strcmp(arg[0], law_names[i]) == 0) law = i;
    if (law < 0) error->all(FLERR, std::string("bond_style deto: unknown law ") + arg[0]);
    a = utils::numeric(FLERR, arg[1], false, lmp);
    if (!(a > 0.0)) error->all(FLERR, "bond_style deto: A must be > 0");
    weight_name.clear();
    weight_index = -1;
    if (narg == 4) {
      // fix property/atom d_NAME stores its values under NAME
      weight_name = (strncmp(arg[3], "d_", 2) == 0) ? arg[3] + 2 : arg[3];
      if (weight_name.empty()) error->all(FLERR, "bond_style deto weights: empty property name");
    }
  }

  // the weights' per-atom property, looked up at the start of every run (it may be defined
  // after bond_style, and LAMMPS renumbers custom properties when one is removed)
  void init_style() override
  {
    if (weight_name.empty()) return;
    int flag = -1, cols = -1;
    weight_index = atom->find_custom(weight_name.c_str(), flag, cols);
    if (weight_index < 0 || flag != 1 || cols != 0)
      error->all(FLERR, "bond_style deto weights: no per-atom double property d_" + weight_name +
                            " (define it with fix property/atom d_" + weight_name + " ghost yes)");
  }

  void compute(int eflag, int vflag) override
  {
    ev_init(eflag, vflag);
    if (weight_name.empty())
      dispatch<false>(eflag);
    else
      dispatch<true>(eflag);
  }

  template <bool WEIGHTS> void dispatch(int eflag)
  {
    switch (law) {
      case TANH: loop<TANH, WEIGHTS>(eflag); break;
      case EXP_TENSION_SOFT: loop<EXP_TENSION_SOFT, WEIGHTS>(eflag); break;
      case EXP_COMPRESSION_SOFT: loop<EXP_COMPRESSION_SOFT, WEIGHTS>(eflag); break;
      case SINH: loop<SINH, WEIGHTS>(eflag); break;
      case MORSE: loop<MORSE, WEIGHTS>(eflag); break;
      default: loop<HARMONIC, WEIGHTS>(eflag);
    }
  }

  // K w_i w_j as (K w_a) w_b, a the end of smaller atom ID
  inline double weighted(double k_type, const double *w, const tagint *tag, int i1, int i2) const
  {
    return (tag[i1] < tag[i2]) ? (k_type * w[i1]) * w[i2] : (k_type * w[i2]) * w[i1];
  }

  // the force loop with the law (and the weights or not) fixed at compile time, so that each
  // law's loop is branch-free
  template <int LAW, bool WEIGHTS> void loop(int eflag)
  {
    double ebond = 0.0, g = 0.0, dg = 0.0, fbond;
    double **x = atom->x;
    double **f = atom->f;
    int **bondlist = neighbor->bondlist;
    const int nbondlist = neighbor->nbondlist;
    const int nlocal = atom->nlocal;
    const int newton_bond = force->newton_bond;
    const double ia = 1.0 / a;
    const double *w = WEIGHTS ? weights() : nullptr;
    const tagint *tag = atom->tag;

    for (int n = 0; n < nbondlist; n++) {
      const int i1 = bondlist[n][0];
      const int i2 = bondlist[n][1];
      const int type = bondlist[n][2];
      const double delx = x[i1][0] - x[i2][0];
      const double dely = x[i1][1] - x[i2][1];
      const double delz = x[i1][2] - x[i2][2];
      const double r = std::sqrt(delx * delx + dely * dely + delz * delz);
      law_eval<LAW>(a, ia, r - r0[type], g, dg);
      const double kb = WEIGHTS ? weighted(k[type], w, tag, i1, i2) : k[type];
      fbond = (r > 0.0) ? -kb * dg / r : 0.0;
      if (eflag) ebond = kb * g;
      if (newton_bond || i1 < nlocal) {
        f[i1][0] += delx * fbond;
        f[i1][1] += dely * fbond;
        f[i1][2] += delz * fbond;
      }
      if (newton_bond || i2 < nlocal) {
        f[i2][0] -= delx * fbond;
        f[i2][1] -= dely * fbond;
        f[i2][2] -= delz * fbond;
      }
      if (evflag) ev_tally(i1, i2, nlocal, newton_bond, ebond, fbond, delx, dely, delz);
    }
  }

  void coeff(int narg, char **arg) override
  {
    if (narg == 5 && strcmp(arg[1], "memory") == 0) {
      coeff_from_memory(arg);
      return;
    }
    if (narg != 3) error->all(FLERR, "Incorrect args for bond coefficients: expected N K R0 or N memory ADDRESS COUNT R0");
    if (!allocated) allocate();
    int ilo, ihi;
    utils::bounds(FLERR, arg[0], 1, atom->nbondtypes, ilo, ihi, error);
    double k_one = utils::numeric(FLERR, arg[1], false, lmp);
    double r0_one = utils::numeric(FLERR, arg[2], false, lmp);
    int count = 0;
    for (int i = ilo; i <= ihi; i++) {
      k[i] = k_one;
      r0[i] = r0_one;
      setflag[i] = 1;
      count++;
    }
    if (count == 0) error->all(FLERR, "Incorrect args for bond coefficients");
  }

  double equilibrium_distance(int i) override { return r0[i]; }

  void write_restart(FILE *) override { error->all(FLERR, "bond_style deto does not write restart files"); }
  void read_restart(FILE *) override { error->all(FLERR, "bond_style deto does not read restart files"); }

  void write_data(FILE *fp) override
  {
    for (int i = 1; i <= atom->nbondtypes; i++) fprintf(fp, "%d %.17g %.17g\n", i, k[i], r0[i]);
  }

  double single(int type, double rsq, int i, int j, double &fforce) override
  {
    double r = std::sqrt(rsq), g, dg, d = r - r0[type], ia = 1.0 / a;
    switch (law) {
      case TANH: law_eval<TANH>(a, ia, d, g, dg); break;
      case EXP_TENSION_SOFT: law_eval<EXP_TENSION_SOFT>(a, ia, d, g, dg); break;
      case EXP_COMPRESSION_SOFT: law_eval<EXP_COMPRESSION_SOFT>(a, ia, d, g, dg); break;
      case SINH: law_eval<SINH>(a, ia, d, g, dg); break;
      case MORSE: law_eval<MORSE>(a, ia, d, g, dg); break;
      default: law_eval<HARMONIC>(a, ia, d, g, dg);
    }
    const double kb = weight_name.empty() ? k[type] : weighted(k[type], weights(), atom->tag, i, j);
    fforce = (r > 0.0) ? -kb * dg / r : 0.0;
    return kb * g;
  }

  void *extract(const char *str, int &dim) override
  {
    dim = 1;
    if (strcmp(str, "r0") == 0) return (void *) r0;
    if (strcmp(str, "k") == 0) return (void *) k;
    return nullptr;
  }

 private:
  void coeff_from_memory(char **arg)
  {
    if (!allocated) allocate();
    int ilo, ihi;
    utils::bounds(FLERR, arg[0], 1, atom->nbondtypes, ilo, ihi, error);
    const unsigned long long address = std::strtoull(arg[2], nullptr, 0);
    const bigint count = utils::bnumeric(FLERR, arg[3], false, lmp);
    const double r0_one = utils::numeric(FLERR, arg[4], false, lmp);
    if (address == 0 || count != ihi - ilo + 1)
      error->one(FLERR, "bond_coeff memory: expected a non-null ADDRESS and COUNT = the number of bond types given");
    const double *source = reinterpret_cast<const double *>(address);
    std::memcpy(k + ilo, source, sizeof(double) * count);
    for (int i = ilo; i <= ihi; i++) {
      r0[i] = r0_one;
      setflag[i] = 1;
    }
  }

  // the current array of the weights (Atom may reallocate it as atoms arrive)
  const double *weights()
  {
    if (weight_index < 0) init_style();
    return atom->dvector[weight_index];
  }

  int law;
  double a;
  double *k, *r0;
  std::string weight_name;    // the weights' per-atom property (without d_), empty: per-type K alone
  int weight_index;           // its index in Atom::dvector, from init_style

  void allocate()
  {
    allocated = 1;
    const int np1 = atom->nbondtypes + 1;
    memory->create(k, np1, "bond:k");
    memory->create(r0, np1, "bond:r0");
    memory->create(setflag, np1, "bond:setflag");
    for (int i = 1; i < np1; i++) setflag[i] = 0;
  }
};

}    // namespace LAMMPS_NS

// The registration record LAMMPS' `plugin load` expects (its PLUGIN package's ABI).
extern "C" {
typedef void *(deto_factory1)(void *);
typedef struct {
  const char *version;
  const char *style;
  const char *name;
  const char *info;
  const char *author;
  union {
    deto_factory1 *v1;
    void *v2;
  } creator;
  void *handle;
} deto_plugin_t;
typedef void (*deto_regfunc)(deto_plugin_t *, void *);

static void *deto_creator(void *lmp)
{
  return (void *) new LAMMPS_NS::BondDeto((LAMMPS_NS::LAMMPS *) lmp);
}

void lammpsplugin_init(void *lmp, void *handle, void *regfunc)
{
  deto_plugin_t plugin;
  plugin.version = ((LAMMPS_NS::LAMMPS *) lmp)->version;
  plugin.style = "bond";
  plugin.name = "deto";
  plugin.info = "deto_lammps bond laws E = k g(r - r0)";
  plugin.author = "deto_lammps";
  plugin.creator.v1 = &deto_creator;
  plugin.handle = handle;
  (*(deto_regfunc) regfunc)(&plugin, lmp);
}

// Registers the style with one LAMMPS instance directly, in the map that `plugin load` fills
// (Force::bond_map). deto_lammps calls this through ctypes for every instance it creates:
// LAMMPS before 2025 keeps one plugin registry per process and ignores a second `plugin load`
// of a style ("must unload existing deto plugin first"), so a second instance living beside
// the first would lack bond_style deto; and this way no PLUGIN package is needed either.
void deto_register(void *lmp)
{
  LAMMPS_NS::Force *force = ((LAMMPS_NS::LAMMPS *) lmp)->force;
  (*force->bond_map)["deto"] = [](LAMMPS_NS::LAMMPS *l) -> LAMMPS_NS::Bond * {
    return new LAMMPS_NS::BondDeto(l);
  };
}
}
