/* pa_status.h — integer status codes returned by every generated controller function.
 * The rules for the torque and the state of each are in pa_step.h (identical in pyadapt). */
#ifndef PA_STATUS_H
#define PA_STATUS_H

#define PA_OK 0                /* step done, torque valid */
#define PA_ERR_CONFIG 1        /* init: invalid configuration (nothing initialised) */
#define PA_ERR_INPUT 2         /* non-finite reference (or reset with a non-finite y0): gravity
                                  hold torque, state kept */
#define PA_ERR_STATE 3         /* the state could not be advanced normally: retried with the
                                  adaptation frozen, else re-initialised from the measurement;
                                  torque = the law at the last good state (or gravity hold) */
#define PA_WARN_COVARIANCE 4   /* EKF: P lost positive definiteness (counted in cov_events; P
                                  re-initialised after reinit_after in a row); torque valid */
#define PA_WARN_OUTLIER 5      /* a joint's sample was rejected (non-finite, out of range, jump,
                                  innovation gate): replaced by the prediction, adaptation
                                  frozen for the sample; torque valid */

#endif /* PA_STATUS_H */
