/* Force-included (-include fpcontrol_precision.h) into every source of the library: one
 * switch, -DFPCONTROL_FLOAT=float, sets the precision of fpcontrol's code, of the QP
 * solver (DAQP_SINGLE_PRECISION) and of the CasADi-generated functions (casadi_real). */
#ifndef FPCONTROL_PRECISION_H
#define FPCONTROL_PRECISION_H
#define FPCONTROL_TYPE_float 1
#define FPCONTROL_TYPE_double 2
#define FPCONTROL_CAT_(a, b) a##b
#define FPCONTROL_CAT(a, b) FPCONTROL_CAT_(a, b)
#ifdef FPCONTROL_FLOAT
#if FPCONTROL_CAT(FPCONTROL_TYPE_, FPCONTROL_FLOAT) == 1
#define DAQP_SINGLE_PRECISION
#endif
#define casadi_real FPCONTROL_FLOAT
#endif
#endif
