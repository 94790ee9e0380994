// The N-joint plant's tanh sub-steps (sim_plant/generic.py, Integrator.tanh) compiled against
// Pinocchio's own headers: the same ABA, CRBA and sparse Cholesky as the Python path, without a
// Python call per vector operation (docs/robots.md, section 1, "The compiled sub-step").
//
// The model comes in as Pinocchio's own serialization (pin.Model.saveToString), so this file
// holds no dynamics of its own. Python owns nothing here: it reads and writes the state through
// the buffers nbc_buffer returns (numpy views), then calls nbc_mass / nbc_tanh.
//
// Built by tools/build_native.py (`make setup`); loaded with ctypes by sim_plant/native.py,
// which checks it against the Python path before it uses it.
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/cholesky.hpp>
#include <pinocchio/serialization.hpp>

#include <cmath>
#include <cstring>
#include <exception>
#include <memory>
#include <string>

namespace {

using Vector = Eigen::VectorXd;
using Matrix = Eigen::MatrixXd;

struct Substep {
  pinocchio::Model model;
  pinocchio::Data data;  // ABA and CRBA
  pinocchio::Data chol;  // holds M + h D and its factor
  Vector fv, fc, inv_eps;
  // shared with Python (nbc_buffer): the state, the torque, M
  Vector q, v, tau;
  Matrix M;
  // work
  Vector s, h_fv, A_diag, y, t, Ma;
  double h_rows = std::nan("");
};

}  // namespace

extern "C" {

// A sub-stepper for the serialized model, viscous fv, Coulomb fc (per joint) and the tanh
// velocity eps; nullptr with the reason in `error` when the model cannot be read.
void* nbc_create(const char* model, long length, const double* fv, const double* fc, double eps,
                 char* error, long error_length) {
  try {
    std::unique_ptr<Substep> s(new Substep());  // freed if the model does not load
    s->model.loadFromString(std::string(model, static_cast<size_t>(length)));
    s->data = pinocchio::Data(s->model);
    s->chol = pinocchio::Data(s->model);
    const int n = s->model.nv;
    s->fv = Eigen::Map<const Vector>(fv, n);
    s->fc = Eigen::Map<const Vector>(fc, n);
    s->inv_eps = Vector::Constant(n, 1.0 / eps);
    s->q = Vector::Zero(s->model.nq);
    s->v = Vector::Zero(n);
    s->tau = Vector::Zero(n);
    s->M = Matrix::Zero(n, n);
    s->s = Vector::Zero(n);
    s->h_fv = Vector::Zero(n);
    s->A_diag = Vector::Zero(n);
    s->y = Vector::Zero(n);
    s->t = Vector::Zero(n);
    s->Ma = Vector::Zero(n);
    return s.release();
  } catch (const std::exception& e) {
    std::strncpy(error, e.what(), static_cast<size_t>(error_length - 1));
    error[error_length - 1] = '\0';
    return nullptr;
  }
}

void nbc_destroy(void* p) { delete static_cast<Substep*>(p); }

int nbc_nq(void* p) { return static_cast<Substep*>(p)->model.nq; }
int nbc_nv(void* p) { return static_cast<Substep*>(p)->model.nv; }

// The address of a shared buffer: 0 q (nq), 1 v (nv), 2 tau (nv), 3 M (nv x nv, column-major).
double* nbc_buffer(void* p, int which) {
  Substep* s = static_cast<Substep*>(p);
  switch (which) {
    case 0: return s->q.data();
    case 1: return s->v.data();
    case 2: return s->tau.data();
    case 3: return s->M.data();
    default: return nullptr;
  }
}

// M = M(q), full symmetric: CRBA fills the upper triangle, the lower one is copied from it.
void nbc_mass(void* p) {
  Substep* s = static_cast<Substep*>(p);
  pinocchio::crba(s->model, s->data, s->q);
  s->M = s->data.M;
  s->M.triangularView<Eigen::StrictlyLower>() = s->M.transpose();
}

// `substeps` sub-steps of length h from (q, v) with tau and M frozen (Integrator.tanh, in the same
// operations and the same order): with y = tanh(v / eps), s = h fc / eps,
//   a  = ABA(q, v, tau - fv v - fc y)
//   v += h (M + h D)^-1 M a,  h D = diag(h fv) + s - s y y
//   q += h v
void nbc_tanh(void* p, int substeps, double h) {
  Substep* s = static_cast<Substep*>(p);
  const pinocchio::Model& model = s->model;
  if (!(h == s->h_rows)) {
    s->s = (h * s->fc).cwiseProduct(s->inv_eps);
    s->h_fv = h * s->fv;
    s->h_rows = h;
  }
  s->chol.M = s->M;
  s->chol.M.diagonal() += s->h_fv;  // M + h D without the Coulomb slope
  s->A_diag = s->chol.M.diagonal();
  Vector& q = s->q;
  Vector& v = s->v;
  for (int k = 0; k < substeps; ++k) {
    // libm's tanh, element by element, as numpy's (Eigen's vectorised tanh is another approximation)
    for (int i = 0; i < v.size(); ++i) s->y[i] = std::tanh(v[i] * s->inv_eps[i]);
    s->t = (s->tau - s->fv.cwiseProduct(v)) - s->fc.cwiseProduct(s->y);
    pinocchio::aba(model, s->data, q, v, s->t);
    s->chol.M.diagonal() = s->A_diag + (s->s - s->s.cwiseProduct(s->y).cwiseProduct(s->y));
    pinocchio::cholesky::decompose(model, s->chol);
    s->Ma.noalias() = s->M * s->data.ddq;
    pinocchio::cholesky::solve(model, s->chol, s->Ma);
    v += h * s->Ma;
    q += h * v;
  }
}

}  // extern "C"
