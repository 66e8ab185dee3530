/* pa_status.h — integer status codes returned by every generated controller function. */
#ifndef PA_STATUS_H
#define PA_STATUS_H

#define PA_OK 0                /* step done, torque valid */
#define PA_ERR_CONFIG 1        /* init: invalid configuration (nothing initialised) */
#define PA_ERR_INPUT 2         /* non-finite measurement or reference: zero torque, state kept */
#define PA_ERR_STATE 3         /* non-finite torque/state or estimated M not positive definite:
                                  zero (or last finite) torque, state kept at its last finite value */
#define PA_WARN_COVARIANCE 4   /* EKF: P lost positive definiteness (counted in cov_events);
                                  torque valid, filter continues */

#endif /* PA_STATUS_H */
