/* FMI 3.0 co-simulation fixture with typed inputs and outputs (meshflight test fixture, compiled by
 * tests/fmi_fixtures.py against the FMI 3 headers fmpy ships).  Stateless, every output feeds through:
 *   y32 = 2 u32      (Float32, vr 2 <- vr 1)        o8  = -i8      (Int8,  vr 12 <- vr 11)
 *   o16 = u16 + 1    (UInt16, vr 22 <- vr 21)       o64 = 3 i64    (Int64, vr 32 <- vr 31)
 *   ob  = !b         (Boolean, vr 42 <- vr 41)      oe  = e        (Enumeration as Int64, vr 52 <- vr 51)
 *   y   = u + 2 i8   (Float64, vr 62 <- vr 61, 11)
 * Every typed getter checks that it is asked only for its own type's value references: a value
 * written or read with the wrong FMI function returns fmi3Error. */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"

typedef struct { float u32; int8_t i8; uint16_t u16; int64_t i64, e; int b; double u; } M;

#define LOOP(cond, body) { size_t i; for (i = 0; i < n; i++) { if (!(cond)) return fmi3Error; body; } return fmi3OK; }

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean log, fmi3InstanceEnvironment env, fmi3LogMessageCallback cb) {
    return NULL;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean log, fmi3Boolean ev, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback cb, fmi3IntermediateUpdateCallback up) {
    M *m = (M *)calloc(1, sizeof(M));
    m->e = 1;
    return m;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_def, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stop_def, fmi3Float64 stop) { return fmi3OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { return fmi3Error; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean np, fmi3Boolean *ev,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    *ev = fmi3False; *term = fmi3False; *early = fmi3False; *last = t + h; return fmi3OK;
}
fmi3Status fmi3GetFloat32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float32 v[], size_t nv)
    LOOP(vr[i] == 1 || vr[i] == 2, v[i] = vr[i] == 1 ? ((M *)c)->u32 : 2 * ((M *)c)->u32)
fmi3Status fmi3SetFloat32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float32 v[], size_t nv)
    LOOP(vr[i] == 1, ((M *)c)->u32 = v[i])
fmi3Status fmi3GetInt8(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int8 v[], size_t nv)
    LOOP(vr[i] == 11 || vr[i] == 12, v[i] = vr[i] == 11 ? ((M *)c)->i8 : (fmi3Int8)(-((M *)c)->i8))
fmi3Status fmi3SetInt8(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int8 v[], size_t nv)
    LOOP(vr[i] == 11, ((M *)c)->i8 = v[i])
fmi3Status fmi3GetUInt16(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt16 v[], size_t nv)
    LOOP(vr[i] == 21 || vr[i] == 22, v[i] = vr[i] == 21 ? ((M *)c)->u16 : (fmi3UInt16)(((M *)c)->u16 + 1))
fmi3Status fmi3SetUInt16(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt16 v[], size_t nv)
    LOOP(vr[i] == 21, ((M *)c)->u16 = v[i])
fmi3Status fmi3GetInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int64 v[], size_t nv)
    LOOP(vr[i] == 31 || vr[i] == 32 || vr[i] == 51 || vr[i] == 52,
         v[i] = vr[i] == 31 ? ((M *)c)->i64 : vr[i] == 32 ? 3 * ((M *)c)->i64 : ((M *)c)->e)
fmi3Status fmi3SetInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int64 v[], size_t nv)
    LOOP(vr[i] == 31 || (vr[i] == 51 && v[i] >= 1 && v[i] <= 2), if (vr[i] == 31) ((M *)c)->i64 = v[i]; else ((M *)c)->e = v[i])
fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv)
    LOOP(vr[i] == 41 || vr[i] == 42, v[i] = vr[i] == 41 ? ((M *)c)->b : !((M *)c)->b)
fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Boolean v[], size_t nv)
    LOOP(vr[i] == 41, ((M *)c)->b = v[i] ? 1 : 0)
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv)
    LOOP(vr[i] == 61 || vr[i] == 62, v[i] = vr[i] == 61 ? ((M *)c)->u : ((M *)c)->u + 2.0 * ((M *)c)->i8)
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv)
    LOOP(vr[i] == 61, ((M *)c)->u = v[i])
fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3String v[], size_t nv)
    LOOP(vr[i] == 70, v[i] = "typed")
fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3String v[], size_t nv)
    LOOP(vr[i] == 70, (void)0)
