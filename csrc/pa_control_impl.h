/* pa_control_impl.h — the three controllers' sampled-data steps, written once for every robot.
 *
 * Hand-written, robot-agnostic. A generated <name>_control.c includes it after defining:
 *   pa_real, PA_R(x), PA_SQRT(x),      real type, literal, square root and round-to-nearest-even
 *   PA_RINT(x)                         of the robot
 *   PA_N, PA_P, PA_NX, PA_NW           dimensions (compile-time)
 *   PA_FN(x)                           name prefix: PA_FN(lk_step) -> <name>_lk_step
 *   PA_GRAVITY ... PA_EKF_MODEL        the robot's model kernels
 * and including pa_linalg.h. The structs are declared in the generated <name>_control.h.
 *
 * One file per concern, each readable top to bottom:
 *   pa_physical.h     physically consistent estimates (parameters = "physical" only)
 *   pa_step.h         the step machinery every controller shares: measurement gate, torque,
 *                     RK4 with the inputs held, fault semantics (documented there)
 *   pa_lee_khalil.h   Eqs. (9)-(12)
 *   pa_craig.h        Eqs. (13)-(17)
 *   pa_ekf.h          Eqs. (13)-(14), (18)-(26)
 *   pa_closed_loop.h  plant and sampled closed loop (hosted builds; define PA_NO_CLOSED_LOOP to
 *                     leave it out of firmware)
 */

#include "pa_physical.h"
#include "pa_step.h"
#include "pa_lee_khalil.h"
#include "pa_craig.h"
#include "pa_ekf.h"
#ifndef PA_NO_CLOSED_LOOP
#include "pa_closed_loop.h"
#endif
