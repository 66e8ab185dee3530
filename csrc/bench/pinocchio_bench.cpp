// pinocchio_bench.cpp — calls one Pinocchio algorithm, for `pyadapt bench --against pinocchio`.
//
// Usage: pinocchio_bench MODEL INPUTS COUNT CALLS ALGORITHM
// MODEL is the text export of pyadapt/pinbench.py (the robot's kinematic tree as Pinocchio
// builds it from the spec's URDF: joint types, placements, inertias, gravity); INPUTS holds
// COUNT rows of 3 nv doubles (q, v, a-or-tau). ALGORITHM: rnea, crba, coriolis, regressor,
// aba_derivatives. Prints the wall time per call in ns and a checksum; CALLS = 0 does all but
// the calls, so two callgrind counts give the instructions per call.
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/regressor.hpp>

#include <ctime>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

using namespace pinocchio;

static JointModel make_joint(const std::string &kind, const Eigen::Vector3d &axis)
{
    if (kind == "RX") return JointModelRX();
    if (kind == "RY") return JointModelRY();
    if (kind == "RZ") return JointModelRZ();
    if (kind == "PX") return JointModelPX();
    if (kind == "PY") return JointModelPY();
    if (kind == "PZ") return JointModelPZ();
    if (kind == "RevoluteUnaligned") return JointModelRevoluteUnaligned(axis);
    if (kind == "PrismaticUnaligned") return JointModelPrismaticUnaligned(axis);
    std::fprintf(stderr, "unsupported joint type %s\n", kind.c_str());
    std::exit(2);
}

static Model load_model(const char *path)
{
    std::ifstream in(path);
    Model model;
    int joints;
    double g[3];
    in >> joints >> g[0] >> g[1] >> g[2];
    model.gravity.linear(Eigen::Vector3d(g[0], g[1], g[2]));
    for (int i = 0; i < joints; ++i) {
        std::string name, kind;
        int parent;
        Eigen::Vector3d axis, p, lever;
        Eigen::Matrix3d R, I;
        double mass, armature;
        in >> name >> kind >> parent >> axis[0] >> axis[1] >> axis[2];
        for (int r = 0; r < 3; ++r) for (int c = 0; c < 3; ++c) in >> R(r, c);
        in >> p[0] >> p[1] >> p[2] >> mass >> lever[0] >> lever[1] >> lever[2];
        for (int r = 0; r < 3; ++r) for (int c = 0; c < 3; ++c) in >> I(r, c);
        in >> armature;
        JointIndex id = model.addJoint((JointIndex)parent, make_joint(kind, axis), SE3(R, p), name);
        model.appendBodyToJoint(id, Inertia(mass, lever, I), SE3::Identity());
        model.armature[model.joints[id].idx_v()] = armature;
    }
    if (!in) {
        std::fprintf(stderr, "%s: cannot read the model\n", path);
        std::exit(2);
    }
    return model;
}

int main(int argc, char **argv)
{
    if (argc != 6) {
        std::fprintf(stderr, "usage: %s MODEL INPUTS COUNT CALLS ALGORITHM\n", argv[0]);
        return 2;
    }
    Model model = load_model(argv[1]);
    Data data(model);
    const long count = std::atol(argv[3]), calls = std::atol(argv[4]);
    const std::string algo = argv[5];
    const int nv = model.nv;
    std::vector<double> rows((size_t)count * 3 * nv);
    FILE *fh = std::fopen(argv[2], "rb");
    if (!fh || std::fread(rows.data(), sizeof(double) * 3 * nv, (size_t)count, fh) != (size_t)count) {
        std::fprintf(stderr, "%s: cannot read %ld input rows\n", argv[2], count);
        return 2;
    }
    std::fclose(fh);
    int which = algo == "rnea" ? 0 : algo == "crba" ? 1 : algo == "coriolis" ? 2
        : algo == "regressor" ? 3 : algo == "aba_derivatives" ? 4 : -1;
    if (which < 0) {
        std::fprintf(stderr, "unknown algorithm %s\n", algo.c_str());
        return 2;
    }
    double sum = 0.0;
    timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < calls; ++k) {
        const double *row = rows.data() + (size_t)(k % count) * 3 * nv;
        Eigen::Map<const Eigen::VectorXd> q(row, nv), v(row + nv, nv), a(row + 2 * nv, nv);
        switch (which) {
        case 0: sum += rnea(model, data, q, v, a)[0]; break;
        case 1: sum += crba(model, data, q)(0, 0); break;
        case 2: sum += computeCoriolisMatrix(model, data, q, v)(0, 0); break;
        case 3: sum += computeJointTorqueRegressor(model, data, q, v, a)(0, 0); break;
        default: computeABADerivatives(model, data, q, v, a); sum += data.ddq_dq(0, 0); break;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    std::printf("%.3f %.17g\n", calls ? ((t1.tv_sec - t0.tv_sec) * 1e9
                                        + (t1.tv_nsec - t0.tv_nsec)) / (double)calls : 0.0, sum);
    return 0;
}
