<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="typed3" instantiationToken="{3b7e2c10-typed3}"
  description="FMI 3 typed inputs and outputs (meshflight test fixture)" generationTool="meshflight tests"
  variableNamingConvention="structured">
  <CoSimulation modelIdentifier="typed3" canHandleVariableCommunicationStepSize="true"/>
  <TypeDefinitions>
    <EnumerationType name="Gear"><Item name="low" value="1"/><Item name="high" value="2"/></EnumerationType>
  </TypeDefinitions>
  <ModelVariables>
    <Float32 name="u32" valueReference="1" causality="input" variability="continuous" start="0" unit="m"/>
    <Float32 name="y32" valueReference="2" causality="output" variability="continuous" unit="m"/>
    <Int8 name="i8" valueReference="11" causality="input" variability="discrete" start="0"/>
    <Int8 name="o8" valueReference="12" causality="output" variability="discrete"/>
    <UInt16 name="u16" valueReference="21" causality="input" variability="discrete" start="0"/>
    <UInt16 name="o16" valueReference="22" causality="output" variability="discrete"/>
    <Int64 name="i64" valueReference="31" causality="input" variability="discrete" start="0"/>
    <Int64 name="o64" valueReference="32" causality="output" variability="discrete"/>
    <Boolean name="b" valueReference="41" causality="input" variability="discrete" start="false"/>
    <Boolean name="ob" valueReference="42" causality="output" variability="discrete"/>
    <Enumeration name="e" declaredType="Gear" valueReference="51" causality="input" variability="discrete" start="1"/>
    <Enumeration name="oe" declaredType="Gear" valueReference="52" causality="output" variability="discrete"/>
    <Float64 name="u" valueReference="61" causality="input" variability="continuous" start="0"/>
    <Float64 name="y" valueReference="62" causality="output" variability="continuous"/>
    <String name="tag" valueReference="70" causality="parameter" variability="fixed"><Start value="typed"/></String>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2" dependencies="1"/>
    <Output valueReference="12" dependencies="11"/>
    <Output valueReference="22" dependencies="21"/>
    <Output valueReference="32" dependencies="31"/>
    <Output valueReference="42" dependencies="41"/>
    <Output valueReference="52" dependencies="51"/>
    <Output valueReference="62" dependencies="61 11"/>
  </ModelStructure>
</fmiModelDescription>
