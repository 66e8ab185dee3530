/* pa_integrator.h — values of every controller config's `integrator` field (the semantics of
 * both are in pa_step.h, item 4; pyadapt.controllers.base.INTEGRATORS reads the names from here). */
#ifndef PA_INTEGRATOR_H
#define PA_INTEGRATOR_H

#define PA_INTEGRATOR_RK4 0       /* one classical RK4 step per sample (the default) */
#define PA_INTEGRATOR_DISCRETE 1  /* the discrete-time form: observers by their exact
                                     zero-order-hold discretisation and Euler adaptation
                                     (Lee-Khalil, Craig), one update and one prediction (EKF) */

#endif /* PA_INTEGRATOR_H */
