<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="typed2" guid="{7a0c1d2e-3f40-4b5c-8d6e-7f8091a2b3c4}"
  description="typed variables, an alias output and FMU state (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="typed2" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="false" providesDirectionalDerivative="false"/>
  <TypeDefinitions>
    <SimpleType name="Mode"><Enumeration><Item name="slow" value="1"/><Item name="mid" value="2"/><Item name="fast" value="3"/></Enumeration></SimpleType>
  </TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="2"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous" initial="exact">
      <Real start="0.5" unit="m"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local" variability="continuous" initial="calculated">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous">
      <Real start="0" unit="m"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/></ScalarVariable>
    <ScalarVariable name="tau" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.4" unit="s"/></ScalarVariable>
    <ScalarVariable name="xo" valueReference="0" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="10" causality="input" variability="discrete">
      <Integer start="0"/></ScalarVariable>
    <ScalarVariable name="cnt" valueReference="11" causality="output" variability="discrete" initial="calculated">
      <Integer/></ScalarVariable>
    <ScalarVariable name="mode" valueReference="12" causality="input" variability="discrete">
      <Enumeration declaredType="Mode" start="1"/></ScalarVariable>
    <ScalarVariable name="b" valueReference="20" causality="input" variability="discrete">
      <Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="flag" valueReference="21" causality="output" variability="discrete" initial="calculated">
      <Boolean/></ScalarVariable>
    <ScalarVariable name="label" valueReference="30" causality="parameter" variability="fixed" initial="exact">
      <String start="lag"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4" dependencies="1 3"/>
      <Unknown index="6" dependencies="1"/>
      <Unknown index="8" dependencies="7 9"/>
      <Unknown index="11" dependencies="10"/>
    </Outputs>
    <Derivatives>
      <Unknown index="2" dependencies="1 3"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2" dependencies="1 3"/>
      <Unknown index="4" dependencies="1 3"/>
      <Unknown index="6" dependencies="1"/>
      <Unknown index="8" dependencies="7 9"/>
      <Unknown index="11" dependencies="10"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
