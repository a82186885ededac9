<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="segv_fmu" guid="{6d1f0c52-0c8e-4b8e-9c39-5e6a1c9d0a01}"
  generationTool="tests/plants/cfmu" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="segv_fmu" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="x1" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="x2" valueReference="1" causality="output" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="crash_at" valueReference="3" causality="parameter" variability="fixed" initial="exact"><Real start="0.5"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1"/><Unknown index="2"/></Outputs>
    <InitialUnknowns/>
  </ModelStructure>
</fmiModelDescription>
