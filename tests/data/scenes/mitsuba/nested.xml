<scene version="3.0.0">
    <default name="spp" value="4"/>
    <include filename="materials.xml"/>
    <bsdf type="roughconductor" id="metal">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="$rough"/>
        <string name="material" value="none"/>
    </bsdf>
    <bsdf type="roughplastic" id="spare">
        <float name="alpha" value="0.3"/>
    </bsdf>
    <bsdf type="blendbsdf" id="blend">
        <float name="weight" value="0.25"/>
        <ref id="metal"/>
        <bsdf type="roughplastic">
            <float name="alpha" value="0.05"/>
        </bsdf>
    </bsdf>
    <sensor type="perspective">
        <transform name="to_world">
            <lookat origin="0, -4, 3" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <float name="fov" value="50"/>
        <film type="hdrfilm">
            <integer name="width" value="48"/>
            <integer name="height" value="36"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="1.5"/>
        </transform>
        <ref id="blend"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="1.2" y="0.5" z="0.6"/>
        <float name="radius" value="0.5"/>
        <bsdf type="twosided">
            <bsdf type="diffuse"/>
        </bsdf>
    </shape>
    <shape type="disk">
        <transform name="to_world">
            <rotate x="1" angle="-70"/>
            <translate x="-1.3" y="0.8" z="0.7"/>
        </transform>
        <bsdf type="twosided" id="sides">
            <ref id="white"/>
            <bsdf type="roughconductor">
                <float name="alpha" value="0.4"/>
                <string name="material" value="none"/>
            </bsdf>
        </bsdf>
    </shape>
</scene>
