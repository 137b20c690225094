/* A minimal FMI 2.0 co-simulation host in C: a second importer of the hevtwin FMU, not fmpy.
 *
 *   fmi2_host UNZIPPED_FMU MODEL_IDENTIFIER GUID STEP N_STEPS T_REQUEST VR_REQUEST VR_OUT...
 *
 * Loads UNZIPPED_FMU/binaries/linux64/MODEL_IDENTIFIER.so, instantiates it (co-simulation, logging
 * on), runs setup/enter/exit initialisation from t = 0, sets the Boolean VR_REQUEST true at the
 * first communication point >= T_REQUEST, takes N_STEPS doStep calls of STEP seconds, and prints
 * a CSV of time and the Real outputs VR_OUT... at t = 0 and after every step (%.17g). The FMU's
 * log goes to stderr. Exit code 0 on success, 1 when a call fails.
 *
 * The FMU runs Python (pythonfmu): its library does not link libpython, so run this host with
 * LD_PRELOAD=<libpython3.X.so> and PYTHONHOME / PYTHONPATH where hevtwin is installed
 * (docs/fmu.md, "A second importer"). Build: gcc -O2 -o fmi2_host fmi2_host.c -ldl
 * The few FMI 2.0 types it needs are declared here (FMI 2.0.4 standard, fmi2TypesPlatform.h and
 * fmi2FunctionTypes.h), so it needs no header from elsewhere. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
typedef fmi2Status (*Call)(fmi2Component);
typedef fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Status (*SetBoolean)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Boolean *);
typedef void (*FreeInstance)(fmi2Component);

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    fprintf(stderr, "[%s] %d %s: %s\n", instance, (int)status, category ? category : "", message);
}

static void *symbol(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "fmi2_host: %s not found: %s\n", name, dlerror());
        exit(1);
    }
    return f;
}

static int check(fmi2Status status, const char *call)
{
    if (status > fmi2Warning) {
        fprintf(stderr, "fmi2_host: %s returned status %d\n", call, (int)status);
        return 1;
    }
    return 0;
}

static void print_row(double t, GetReal get_real, fmi2Component c, const fmi2ValueReference *vr, size_t n,
                      fmi2Real *y)
{
    get_real(c, vr, n, y);
    printf("%.17g", t);
    for (size_t i = 0; i < n; i++)
        printf(",%.17g", y[i]);
    printf("\n");
}

int main(int argc, char **argv)
{
    if (argc < 9) {
        fprintf(stderr, "usage: %s UNZIPPED_FMU MODEL_IDENTIFIER GUID STEP N_STEPS T_REQUEST VR_REQUEST VR_OUT...\n",
                argv[0]);
        return 2;
    }
    const char *dir = argv[1], *model = argv[2], *guid = argv[3];
    double h = atof(argv[4]), t_request = atof(argv[6]);
    long n_steps = atol(argv[5]);
    fmi2ValueReference vr_request = (fmi2ValueReference)atol(argv[7]);
    size_t n_out = (size_t)(argc - 8);
    fmi2ValueReference *vr = calloc(n_out, sizeof *vr);
    fmi2Real *y = calloc(n_out, sizeof *y);
    for (size_t i = 0; i < n_out; i++)
        vr[i] = (fmi2ValueReference)atol(argv[8 + i]);

    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    snprintf(resources, sizeof resources, "file://%s/resources", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fmi2_host: cannot load %s: %s\n", path, dlerror());
        return 1;
    }
    Instantiate instantiate = (Instantiate)symbol(lib, "fmi2Instantiate");
    SetupExperiment setup = (SetupExperiment)symbol(lib, "fmi2SetupExperiment");
    Call enter = (Call)symbol(lib, "fmi2EnterInitializationMode");
    Call exit_init = (Call)symbol(lib, "fmi2ExitInitializationMode");
    Call terminate = (Call)symbol(lib, "fmi2Terminate");
    DoStep do_step = (DoStep)symbol(lib, "fmi2DoStep");
    GetReal get_real = (GetReal)symbol(lib, "fmi2GetReal");
    SetBoolean set_boolean = (SetBoolean)symbol(lib, "fmi2SetBoolean");
    FreeInstance free_instance = (FreeInstance)symbol(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", fmi2CoSimulation, guid, resources, &callbacks, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2_host: fmi2Instantiate failed\n");
        return 1;
    }
    int failed = check(setup(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment")
                 || check(enter(c), "fmi2EnterInitializationMode")
                 || check(exit_init(c), "fmi2ExitInitializationMode");
    double t = 0.0;
    int requested = 0;
    if (!failed)
        print_row(t, get_real, c, vr, n_out, y);
    for (long k = 0; k < n_steps && !failed; k++) {
        if (!requested && t >= t_request - 1e-9) {
            const fmi2Boolean on = 1;
            failed = check(set_boolean(c, &vr_request, 1, &on), "fmi2SetBoolean");
            requested = 1;
        }
        failed = failed || check(do_step(c, t, h, 1), "fmi2DoStep");
        t = (double)(k + 1) * h;
        if (!failed)
            print_row(t, get_real, c, vr, n_out, y);
    }
    failed = check(terminate(c), "fmi2Terminate") || failed;
    free_instance(c);
    dlclose(lib);
    free(vr);
    free(y);
    return failed;
}
